"""Pictures of observations (matplotlib is imported inside the functions)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from marl_ribppo.observations.raster import RasterConfig


def plot_observation(
    observation: np.ndarray,
    raster: RasterConfig,
    scene: np.ndarray | None,
    out: str | Path,
    title: str = "",
) -> Path:
    """Every channel of an image observation (the newest frame of a stack), and the scene."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(raster.channels)
    frame = observation[-len(names) :]
    rows = len(names) + (1 if scene is not None else 0)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 1.6 * rows + 0.6), squeeze=False)
    extent = (-raster.behind, raster.ahead, frame.shape[1] * raster.res_y, 0.0)
    k = 0
    if scene is not None:
        axes[0, 0].imshow(scene)
        axes[0, 0].set_title("rendered scene (highway-env graphics)", fontsize=9)
        axes[0, 0].axis("off")
        k = 1
    for i, name in enumerate(names):
        ax = axes[k + i, 0]
        im = ax.imshow(
            frame[i],
            cmap="magma" if name == "risk" else "gray",
            vmin=0.0,
            vmax=1.0,
            extent=extent,
            aspect="auto",
            interpolation="nearest",
        )
        ax.set_title(f"channel '{name}'", fontsize=9)
        ax.set_ylabel("lateral [m]", fontsize=8)
        fig.colorbar(im, ax=ax, fraction=0.02, pad=0.01)
    axes[-1, 0].set_xlabel("longitudinal offset from the ego [m]", fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    path = Path(out)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
