"""Picture of the safety-assisted lane change, after the paper's Fig. 7 (Section VI.A).

matplotlib is imported inside `plot_shield`, so importing `marl_ribppo.shield` stays light.
"""

from __future__ import annotations

import math
import pathlib

import numpy as np

from marl_ribppo.actions import Action
from marl_ribppo.risk.fields import dynamic_risk, static_risk
from marl_ribppo.shield.core import SafetyShield, ShieldParams
from marl_ribppo.state import TrafficState

EGO_SPEED = 23.0  # [m/s]
FRONT_GAP = 32.0  # [m] bumper-to-bumper gap to the target lane's front vehicle
FRONT_SPEED = 24.0  # [m/s]
REAR_CLOSING = 4.0  # [m/s] how much faster the target lane's rear vehicle is
BORDERLINE = 0.9  # the default scene's R_total as a fraction of R_safe


def fig7_scene(params: ShieldParams | None = None) -> TrafficState:
    """The scene of Fig. 7: the AV in the bottom (rightmost) lane changing into the middle
    one, between a front vehicle (FV) and a faster rear vehicle (RV) of that lane.

    The RV's distance is chosen by bisection so that the lane change is borderline safe,
    its ``R_total`` equal to `BORDERLINE` times ``R_safe``, as in the paper's example.
    A third HDV drives ahead of the AV in its own lane. Rows: AV, FV, RV, own-lane HDV.
    """
    p = ShieldParams() if params is None else params
    shield = SafetyShield(p)

    def scene(rear_gap: float) -> TrafficState:
        return TrafficState(
            x=[0.0, FRONT_GAP + 5.0, -(rear_gap + 5.0), 45.0],
            y=[8.0, 4.0, 4.0, 8.0],
            vx=[EGO_SPEED, FRONT_SPEED, EGO_SPEED + REAR_CLOSING, EGO_SPEED - 1.0],
        )

    target = BORDERLINE * p.r_safe
    near, far = 2.0, 80.0  # R_total falls with the RV's gap over this range
    if not math.isfinite(target) or shield.lane_change_risk(scene(far), -1) >= target:
        return scene(far)
    for _ in range(60):
        mid = 0.5 * (near + far)
        if shield.lane_change_risk(scene(mid), -1) > target:
            near = mid
        else:
            far = mid
    return scene(far)


def plot_shield(
    out: str | pathlib.Path,
    params: ShieldParams | None = None,
    scene: TrafficState | None = None,
    direction: int = -1,
) -> pathlib.Path:
    """Draw Fig. 7 for ``scene`` (default `fig7_scene`) and a lane change in ``direction``,
    with the paper's rules (``params`` default: the headway lane keeping, which Fig. 7's
    risk check is calibrated with; docs/shield.md).

    Left: the hybrid field over the road around the AV (the vehicles of the lane change's
    risk set where they are now, felt by an AV at the ego's speed) as a 3-D surface, with
    the lane change's cubic and its N sample points on the road plane. Right: static and
    dynamic risk at each sample (summed over the risk set, with their weights), the
    instantaneous total and its running sum against R_safe. Writes a PNG to ``out``
    (parents created) and returns its path.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm

    p = ShieldParams(lane_keeping="headway") if params is None else params
    state = fig7_scene(p) if scene is None else scene
    shield = SafetyShield(p)
    out = pathlib.Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    action = Action.LANE_LEFT if direction < 0 else Action.LANE_RIGHT
    decision = shield.check(state, action)
    profile = shield.lane_change_profile(state, direction)
    rows = profile.risk_set
    r = p.risk
    lane_w, n_lanes = state.lane_width, state.lane_count
    x0, v0 = float(state.x[0]), float(state.vx[0])

    # The field over the road near the AV (relative x), summed over the risk set.
    xs = np.linspace(-45.0, 55.0, 201)
    ys = np.linspace(-0.5 * lane_w, (n_lanes - 0.5) * lane_w, 61)
    gx, gy = np.meshgrid(xs, ys)
    field = np.zeros_like(gx)
    for k in rows.tolist():
        dx = gx - (float(state.x[k]) - x0)
        dy = gy - float(state.y[k])
        dv = float(state.vx[k]) - v0
        field += r.w_s * static_risk(dx, dy, r) + r.w_d * dynamic_risk(dx, dy, dv, r)

    fig = plt.figure(figsize=(16.0, 7.0))
    grid = fig.add_gridspec(2, 2, width_ratios=(1.55, 1.0), hspace=0.35, wspace=0.08)
    # Drawn in the order given (not by depth), so the road plane stays visible.
    ax3 = fig.add_subplot(grid[:, 0], projection="3d", computed_zorder=False)
    ax3.plot_surface(
        gx, gy, field, cmap=cm.BuPu, linewidth=0, antialiased=True, alpha=0.7, zorder=1
    )
    for k in range(n_lanes + 1):  # lane markings on the road plane
        y_line = (k - 0.5) * lane_w
        ax3.plot(
            xs[[0, -1]],
            [y_line, y_line],
            [0.0, 0.0],
            color="0.35",
            lw=0.8,
            ls="-" if k in (0, n_lanes) else "--",
        )
    names = {0: "AV"}
    target = int(state.lane[0]) + direction
    front_row, rear_row = _target_neighbours(state, target)
    if front_row >= 0:
        names[front_row] = "FV"
    if rear_row >= 0:
        names[rear_row] = "RV"
    for k in range(state.n_vehicles):
        cx, cy = float(state.x[k]) - x0, float(state.y[k])
        half_l, half_w = 0.5 * float(state.length[k]), 0.5 * float(state.width[k])
        bx = [cx - half_l, cx + half_l, cx + half_l, cx - half_l, cx - half_l]
        by = [cy - half_w, cy - half_w, cy + half_w, cy + half_w, cy - half_w]
        colour = "red" if k == 0 else ("black" if k in rows.tolist() else "0.5")
        ax3.plot(bx, by, [0.0] * 5, color=colour, lw=1.6, zorder=6)
        label = names.get(k, f"HDV {k}")
        ax3.text(
            cx,
            cy + half_w + 0.6,
            0.05,
            f"{label} {float(state.vx[k]):.0f} m/s",
            fontsize=7,
            color=colour,
        )
    # The cubic (fine line) and its N samples, on the road plane.
    fine = np.linspace(0.0, 1.0, 101)
    y_end = (int(state.lane[0]) + direction) * lane_w
    y0 = float(state.y[0])
    path_t = fine * p.duration
    path_y = y0 + (y_end - y0) * (3.0 - 2.0 * fine) * fine * fine
    ax3.plot(
        v0 * path_t,
        path_y,
        np.zeros_like(path_t),
        color="red",
        lw=2.2,
        label="AV lane-change cubic",
    )
    ax3.scatter(
        profile.x - x0,
        profile.y,
        np.zeros_like(profile.x),
        color="red",
        s=18,
        depthshade=False,
        label=f"N = {p.n_samples} samples",
    )
    ax3.set_xlabel("x relative to the AV [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("hybrid risk")
    ax3.set_ylim(ys[-1], ys[0])  # lane 0 at the back, as in a top-down view
    ax3.view_init(elev=38, azim=-62)
    ax3.legend(loc="upper left", fontsize=8)
    verdict = "allowed" if decision.allowed else f"vetoed ({decision.reason.value})"
    ax3.set_title(
        "Hybrid field of the lane change's risk set at t = 0 (Sec. VI.A), and the AV's cubic"
        f"\nlane change {action.name}: {verdict}, $R_{{total}}$ = {decision.risk:.2f}, "
        f"$R_{{safe}}$ = {p.r_safe:g}",
        fontsize=10,
    )

    t = profile.t
    ax_a = fig.add_subplot(grid[0, 1])
    ax_a.plot(t, profile.static, "o-", color="tab:blue", ms=3, label="static $w_s R_s$")
    ax_a.plot(t, profile.dynamic, "s-", color="tab:purple", ms=3, label="dynamic $w_d R_d$")
    ax_a.plot(t, profile.total, "-", color="black", lw=1.2, label="instantaneous total")
    ax_a.set_xlabel("t [s]")
    ax_a.set_ylabel("risk at sample")
    ax_a.set_title("Risk at each sample, summed over the risk set", fontsize=10)
    ax_a.legend(fontsize=8)
    ax_a.grid(alpha=0.3)

    ax_b = fig.add_subplot(grid[1, 1])
    ax_b.plot(t, profile.cumulative, "o-", color="tab:red", ms=3, label="cumulative $R_{total}$")
    ax_b.axhline(p.r_safe, color="black", ls="--", lw=1.0, label=f"$R_{{safe}}$ = {p.r_safe:g}")
    ax_b.set_xlabel("t [s]")
    ax_b.set_ylabel("cumulative risk")
    ax_b.set_ylim(0.0, max(p.r_safe, float(profile.cumulative[-1])) * 1.2)
    ax_b.set_title(
        f"Eq. (15): $R_{{total}}$ = {float(profile.cumulative[-1]):.2f} vs. Eq. (16)", fontsize=10
    )
    ax_b.legend(fontsize=8, loc="upper left")
    ax_b.grid(alpha=0.3)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def _target_neighbours(state: TrafficState, lane: int) -> tuple[int, int]:
    from marl_ribppo.selection import neighbours

    return neighbours(state, lane, 0)
