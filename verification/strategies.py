"""Hypothesis strategies for the verification tests, and the settings profiles.

``traffic_states()`` draws scenes that pure components (risk, shield, specs) accept: an
ego (row 0) and up to ``max_hdvs`` HDVs on a straight road, speeds in [0, 40] m/s, lateral
offsets from the lane centres of at most 0.9 m (the ego optionally mid lane change, up to
1.9 m), accelerations in [-6, 3] m/s^2, and no two vehicle boxes overlapping (an HDV that
would overlap an earlier vehicle is dropped, so overlap-freedom holds by construction).

``family_points(family)`` draws points of a manoeuvre family's box (``st.floats`` per
dimension, the bounds included).

Profiles: ``dev`` (50 examples) and ``ci`` (15 examples, derandomized); both without a
deadline, since some properties step the simulator. `load_profile` picks the one named by
the ``HYPOTHESIS_PROFILE`` environment variable (default ``dev``).
"""

from __future__ import annotations

import os
from typing import Any

from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from marl_ribppo.state import DEFAULT_LENGTH, DEFAULT_WIDTH, TrafficState
from verification.families import ManoeuvreFamily, get_family

PROFILES = ("dev", "ci")

settings.register_profile("dev", max_examples=50, deadline=None)
settings.register_profile(
    "ci",
    max_examples=15,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


def load_profile(name: str | None = None) -> str:
    """Load the profile ``name`` (default: ``$HYPOTHESIS_PROFILE`` or ``dev``)."""
    chosen = name or os.environ.get("HYPOTHESIS_PROFILE", "dev")
    if chosen not in PROFILES:
        raise ValueError(f"HYPOTHESIS_PROFILE must be one of {', '.join(PROFILES)}, got {chosen!r}")
    settings.load_profile(chosen)
    return chosen


def _overlaps(a: tuple[float, float], b: tuple[float, float], margin: float = 0.1) -> bool:
    """Whether two vehicle boxes centred at (x, y) overlap (default length and width)."""
    return abs(a[0] - b[0]) < DEFAULT_LENGTH + margin and abs(a[1] - b[1]) < DEFAULT_WIDTH + margin


@st.composite
def traffic_states(
    draw: Any,
    max_hdvs: int = 6,
    lane_count: int = 3,
    lane_width: float = 4.0,
    mid_lane_change: bool = True,
    longitudinal_range: float = 80.0,
) -> TrafficState:
    """A scene with the ego in row 0 and no overlapping vehicles (module docstring)."""
    ego_lane = draw(st.integers(0, lane_count - 1))
    lateral = 1.9 if mid_lane_change and draw(st.booleans()) else 0.9
    ego_y = ego_lane * lane_width + draw(st.floats(-lateral, lateral))
    ego_y = min(max(ego_y, -0.5 * lane_width + 1.0), (lane_count - 0.5) * lane_width - 1.0)
    x0 = 100.0
    xs, ys = [x0], [ego_y]
    vx = [draw(st.floats(0.0, 40.0))]
    vy = [draw(st.floats(-1.5, 1.5)) if lateral > 0.9 else 0.0]
    ax = [draw(st.floats(-6.0, 3.0))]
    for _ in range(draw(st.integers(0, max_hdvs))):
        lane = draw(st.integers(0, lane_count - 1))
        x = x0 + draw(st.floats(-longitudinal_range, longitudinal_range))
        y = lane * lane_width + draw(st.floats(-0.9, 0.9))
        speed = draw(st.floats(0.0, 40.0))
        lat_speed = draw(st.floats(-1.0, 1.0))
        acc = draw(st.floats(-6.0, 3.0))
        if any(_overlaps((x, y), other) for other in zip(xs, ys, strict=True)):
            continue
        xs.append(x)
        ys.append(y)
        vx.append(speed)
        vy.append(lat_speed)
        ax.append(acc)
    return TrafficState(
        x=xs, y=ys, vx=vx, vy=vy, ax=ax, lane_count=lane_count, lane_width=lane_width
    )


@st.composite
def family_points(draw: Any, family: str | ManoeuvreFamily) -> dict[str, float]:
    """A point of the family's box (``st.floats(low, high)`` per dimension)."""
    fam = get_family(family)
    values = [draw(st.floats(d.low, d.high, allow_nan=False)) for d in fam.dimensions]
    return fam.point(values)


__all__ = ["PROFILES", "family_points", "load_profile", "traffic_states"]
