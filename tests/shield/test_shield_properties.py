"""Property-based tests of the safety shield: invariants that hold by construction.

Scenes are drawn on a dyadic grid (positions, speeds and sizes multiples of 1/4, within
magnitudes where every sum and difference the shield forms is exact in binary floating
point), so exact ties between vehicles do occur and invariance checks can ask for bit-equal
results. Each test's docstring gives the argument.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from marl_ribppo.actions import Action
from marl_ribppo.selection import SelectionParams
from marl_ribppo.shield import SafetyShield, ShieldParams
from marl_ribppo.shield.reference import reference_check
from marl_ribppo.state import TrafficState

SETTINGS = settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SHIELDS = {
    "cv": SafetyShield(),
    "ca": SafetyShield(ShieldParams(prediction="constant_acceleration")),
    "rss": SafetyShield(ShieldParams(lane_keeping="rss")),
    "closed": SafetyShield(ShieldParams(selection=SelectionParams(gap_threshold=1000.0))),
}


def quarters(lo: float, hi: float) -> st.SearchStrategy[float]:
    """Multiples of 0.25 in [lo, hi]: exactly representable, and so are their sums."""
    return st.integers(int(lo * 4), int(hi * 4)).map(lambda k: k / 4.0)


@st.composite
def scenes(
    draw: st.DrawFn, min_hdvs: int = 0, max_hdvs: int = 7, min_lanes: int = 2
) -> TrafficState:
    """A road of 2-4 lanes, the ego and up to seven HDVs anywhere near it."""
    lane_count = draw(st.integers(min_lanes, 4))
    n = 1 + draw(st.integers(min_hdvs, max_hdvs))
    lanes = draw(st.lists(st.integers(0, lane_count - 1), min_size=n, max_size=n))
    ys = [4.0 * lane + draw(quarters(-1.5, 1.5)) for lane in lanes]
    ys = [min(max(y, -1.75), 4.0 * (lane_count - 1) + 1.75) for y in ys]
    return TrafficState(
        x=[0.0] + [draw(quarters(-60.0, 60.0)) for _ in range(n - 1)],
        y=ys,
        vx=[draw(quarters(0.0, 36.0)) for _ in range(n)],
        vy=[draw(quarters(-1.0, 1.0)) for _ in range(n)],
        ax=[draw(quarters(-5.0, 2.0)) for _ in range(n)],
        length=[draw(st.sampled_from((4.0, 5.0, 6.0))) for _ in range(n)],
        width=[draw(st.sampled_from((1.75, 2.0))) for _ in range(n)],
        lane_count=lane_count,
    )


@st.composite
def situations(draw: st.DrawFn) -> tuple[TrafficState, int | None, str]:
    """A scene, a target lane of the ego's lane controller (None, or a lane next to it)."""
    state = draw(scenes())
    lane0 = int(state.lane[0])
    options = [None] + [ln for ln in (lane0 - 1, lane0, lane0 + 1) if 0 <= ln < state.lane_count]
    return state, draw(st.sampled_from(options)), draw(st.sampled_from(sorted(SHIELDS)))


TIE = TrafficState(  # two HDVs at the same gap on each side, one alongside the ego
    x=[0.0, 10.0, -10.0, 10.0, 0.0, -20.0], y=[4.0, 0.0, 0.0, 8.0, 4.0, 8.0], vx=[25.0] * 6
)
TIE_BY_CENTRE = TrafficState(  # boxed in; lane 0: equal 6 m gaps, the nearer centre wins
    x=[0.0, -11.5, 10.5, 8.0, -8.0],
    y=[4.0, 0.0, 0.0, 4.0, 4.0],
    vx=[25.0] * 5,
    length=[5.0, 6.0, 4.0, 5.0, 5.0],
)


@SETTINGS
@given(situations(), st.sampled_from(list(Action)))
@example((TIE, None, "closed"), Action.LANE_LEFT)
def test_returned_action_passes_its_own_check(
    situation: tuple[TrafficState, int | None, str], action: Action
) -> None:
    """An allowed action is returned unchanged; a vetoed one becomes IDLE only when the
    lane-keeping margin is >= 0, which is exactly IDLE's own test, and otherwise SLOWER,
    which always passes. Both checks compute the margin from the same front vehicle with
    the same floating-point operations, so no rounding can separate them."""
    state, target, name = situation
    shield = SHIELDS[name]
    decision = shield.check(state, action, target_lane=target)
    again = shield.check(state, decision.action, target_lane=target)
    assert again.allowed and again.action is decision.action
    assert decision.allowed == (decision.action is action)


@SETTINGS
@given(situations())
@example((TIE, None, "closed"))
@example((TIE, 1, "cv"))
def test_mask_agrees_with_check_and_slower_is_always_allowed(
    situation: tuple[TrafficState, int | None, str],
) -> None:
    """`mask` and `check` read the same pass over the scene (the lane changes) or the same
    front vehicle and arithmetic (lane keeping), so they agree action by action; SLOWER is
    allowed by rule, whatever the scene."""
    state, target, name = situation
    shield = SHIELDS[name]
    mask = shield.mask(state, target_lane=target)
    checks = [shield.check(state, a, target_lane=target) for a in Action]
    assert mask.tolist() == [d.allowed for d in checks]
    assert mask[Action.SLOWER] and checks[Action.SLOWER].action is Action.SLOWER
    assert [d.allowed for d in shield.decide(state, target_lane=target)] == mask.tolist()


@SETTINGS
@given(scenes(), quarters(-500.0, 500.0), st.sampled_from(sorted(SHIELDS)))
def test_a_common_longitudinal_shift_changes_no_decision(
    state: TrafficState, offset: float, name: str
) -> None:
    """The shield reads x only through x_k - x_ego. Positions and the offset are multiples
    of 1/4 below 2^10, so x + offset and every difference are exact: the shifted scene
    hands the shield bit-identical numbers, and every decision, risk and margin is equal."""
    shield = SHIELDS[name]
    shifted = state.replace(x=state.x + offset)
    assert np.array_equal(shifted.x - shifted.x[0], state.x - state.x[0])
    for action in Action:
        a, b = shield.check(state, action), shield.check(shifted, action)
        assert (a.action, a.allowed, a.reason) == (b.action, b.allowed, b.reason)
        assert _same_float(a.risk, b.risk) and _same_float(a.gap_margin, b.gap_margin)


@SETTINGS
@given(scenes(min_lanes=3, max_hdvs=6), quarters(-300.0, 300.0), quarters(0.0, 40.0), st.booleans())
def test_lane_change_risk_ignores_vehicles_outside_the_risk_set(
    state: TrafficState, x: float, speed: float, mirrored: bool
) -> None:
    """Put the ego in lane 0 changing into lane 1 (mirrored: in the last lane, changing
    into the one before) and add a vehicle centred two lanes from the ego's lane. The
    selection rule looks at adjacent lanes only and the target lane's neighbours are in
    lane 1, so the new vehicle is outside the risk set, and R_total, a sum over the risk
    set, is unchanged. Its term has weight zero but may reorder the floating-point sum,
    hence the relative band of 1e-12."""
    last = state.lane_count - 1
    ego_lane, direction, far_lane = (last, -1, last - 2) if mirrored else (0, 1, 2)
    base = state.replace(y=np.concatenate(([4.0 * ego_lane], state.y[1:])))
    extra = _with_vehicle(base, x, 4.0 * far_lane, speed)
    shield = SHIELDS["cv"]
    assert extra.n_vehicles - 1 not in shield.risk_set(extra, ego_lane + direction).tolist()
    before = shield.lane_change_risk(base, direction)
    after = shield.lane_change_risk(extra, direction)
    assert math.isclose(before, after, rel_tol=1e-12, abs_tol=1e-300)


@settings(max_examples=50, deadline=None)
@given(situations(), st.sampled_from(list(Action)))
@example((TIE, None, "closed"), Action.LANE_RIGHT)
@example((TIE_BY_CENTRE, None, "closed"), Action.LANE_RIGHT)
def test_reference_loop_agrees_on_dyadic_scenes(
    situation: tuple[TrafficState, int | None, str], action: Action
) -> None:
    """The reference computes the same quantities with select_surrounding, neighbours and
    one Python loop per sample and vehicle; only the order of floating-point operations
    differs, so results agree to 1e-9 (and decisions, away from the threshold)."""
    state, target, name = situation
    shield = SHIELDS[name]
    fast = shield.check(state, action, target_lane=target)
    slow = reference_check(state, action, shield.params, target)
    if not math.isnan(slow.risk) and abs(slow.risk - shield.params.r_safe) < 1e-9:
        return
    assert (fast.action, fast.allowed, fast.reason) == (slow.action, slow.allowed, slow.reason)
    assert _close(fast.risk, slow.risk) and _close(fast.gap_margin, slow.gap_margin)


@SETTINGS
@given(situations())
@example((TIE, None, "closed"))
@example((TIE, None, "cv"))
@example((TIE_BY_CENTRE, None, "closed"))
def test_fused_risk_sets_equal_the_readable_definition(
    situation: tuple[TrafficState, int | None, str],
) -> None:
    """The pass re-implements select_surrounding and neighbours with the same comparisons
    on the same numbers (dyadic scenes make exact ties between vehicles common), so its
    risk sets are `SafetyShield.risk_set`'s exactly."""
    state, target, name = situation
    shield = SHIELDS[name]
    scan = shield._scan(state, target)  # the risk sets are internal to the pass
    n = shield.params.n_samples
    base = int(state.lane[0]) if target is None else target
    for k, lane in enumerate((base - 1, base + 1)):
        rows = scan.weights[k * n]
        assert np.all(scan.weights[k * n : (k + 1) * n] == rows)
        assert np.flatnonzero(rows).tolist() == shield.risk_set(state, lane).tolist()


def _same_float(a: float, b: float) -> bool:
    return (math.isnan(a) and math.isnan(b)) or a == b


def _close(a: float, b: float) -> bool:
    if math.isnan(a) or math.isinf(a):
        return _same_float(a, b)
    return math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-9)


def _with_vehicle(state: TrafficState, x: float, y: float, vx: float) -> TrafficState:
    """``state`` with one more vehicle (default size, no lateral speed or acceleration)."""
    return TrafficState(
        x=np.append(state.x, x),
        y=np.append(state.y, y),
        vx=np.append(state.vx, vx),
        vy=np.append(state.vy, 0.0),
        ax=np.append(state.ax, 0.0),
        length=np.append(state.length, 5.0),
        width=np.append(state.width, 2.0),
        lane_count=state.lane_count,
        lane_width=state.lane_width,
    )
