"""Picture of the three risk fields in the scene of the paper's Fig. 3 (Section III.A).

matplotlib is imported inside `plot_risk_field`, so importing `marl_ribppo.risk` stays
light. The CLI's ``marl-ribppo plot risk-field --out PATH`` calls this function.
"""

from __future__ import annotations

import pathlib

import numpy as np

from marl_ribppo.risk.fields import DEFAULT_RISK, RiskParams, dynamic_risk, static_risk

LANE_WIDTH = 4.0  # [m]
LANE_COUNT = 3

# The scene of Fig. 3: the AV and two HDVs 15 m and 42 m ahead, everyone driving left to
# right. The paper describes both dynamic fields as spreading in the direction of travel;
# with the sigmoid of Eq. (2) that is the field of an HDV faster than the AV, so both HDVs
# are a few m/s faster. Lanes: AV in the middle, one HDV on each side.
# Columns: x [m], lane, vx [m/s].
FIG3_AV = (0.0, 1, 22.0)
FIG3_HDVS = ((15.0, 2, 25.0), (42.0, 0, 26.0))
VEHICLE_SIZE = (5.0, 2.0)  # length, width [m]


def plot_risk_field(out: str | pathlib.Path, params: RiskParams | None = None) -> pathlib.Path:
    """Draw the static, dynamic and hybrid fields of the Fig. 3 scene side by side.

    Each panel shows the field an AV with the scene's AV speed would feel at each point of
    the road, summed over both HDVs (the selection rule is not applied: this pictures the
    fields themselves). Writes a PNG to ``out`` (parent folders are created) and returns
    its path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    p = DEFAULT_RISK if params is None else params
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)

    xs = np.linspace(-20.0, 70.0, 721)
    road_top, road_bottom = -0.5 * LANE_WIDTH, (LANE_COUNT - 0.5) * LANE_WIDTH
    ys = np.linspace(road_top - 1.0, road_bottom + 1.0, 161)
    gx, gy = np.meshgrid(xs, ys)  # (ny, nx) AV positions
    av_x, av_lane, av_v = FIG3_AV
    static = np.zeros_like(gx)
    dynamic = np.zeros_like(gx)
    for hx, lane, hv in FIG3_HDVS:
        dx, dy = gx - hx, gy - lane * LANE_WIDTH
        static += static_risk(dx, dy, p)
        dynamic += dynamic_risk(dx, dy, hv - av_v, p)
    panels = (
        ("Static field $R_s$", static, "(Sec. III.A.1)"),
        ("Dynamic field $R_d$", dynamic, "(Sec. III.A.2)"),
        (
            f"Hybrid field $w_s R_s + w_d R_d$ ($w_s$={p.w_s:g}, $w_d$={p.w_d:g})",
            p.w_s * static + p.w_d * dynamic,
            "",
        ),
    )

    # Stacked panels at equal aspect, so 5 m x 2 m vehicles look like vehicles.
    fig, axes = plt.subplots(3, 1, figsize=(11.0, 7.5), constrained_layout=True)
    extent = (xs[0], xs[-1], ys[-1], ys[0])  # y grows downwards: lane 0 on top
    length, width = VEHICLE_SIZE
    for ax, (title, field, ref) in zip(axes, panels, strict=True):
        image = ax.imshow(field, extent=extent, aspect="equal", cmap="magma", origin="upper")
        fig.colorbar(image, ax=ax, shrink=0.9, label="risk", pad=0.01)
        for k in range(LANE_COUNT + 1):
            y_line = (k - 0.5) * LANE_WIDTH
            edge = k in (0, LANE_COUNT)
            ax.axhline(y_line, color="white", lw=1.2 if edge else 0.8, ls="-" if edge else "--")
        vehicles = [(av_x, av_lane, av_v, "tab:blue", "AV")]
        vehicles += [
            (x, lane, v, "black", f"HDV {i + 1}") for i, (x, lane, v) in enumerate(FIG3_HDVS)
        ]
        for x, lane, v, colour, name in vehicles:
            y = lane * LANE_WIDTH
            ax.add_patch(
                Rectangle(
                    (x - 0.5 * length, y - 0.5 * width),
                    length,
                    width,
                    facecolor=colour,
                    edgecolor="white",
                    lw=0.8,
                )
            )
            ax.annotate(
                f"{name} {v:g} m/s",
                (x, y + 0.5 * width + 0.2),
                color="white",
                fontsize=7,
                ha="center",
                va="top",
            )
        ax.set_title(f"{title} {ref}".strip(), fontsize=10)
        ax.set_xlabel("x [m] (direction of travel)")
        ax.set_ylabel("y [m]")
        ax.set_ylim(ys[-1], ys[0])
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
