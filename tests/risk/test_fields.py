"""Tests of the static, dynamic and hybrid risk fields and of `risk_map` (Section III.A)."""

from __future__ import annotations

import dataclasses
import math
import warnings

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from marl_ribppo.config import ConfigError
from marl_ribppo.risk import (
    RiskParams,
    dynamic_risk,
    ego_risk,
    hybrid_risk,
    risk_map,
    static_risk,
    vehicle_risks,
)
from marl_ribppo.selection import select_surrounding
from marl_ribppo.state import TrafficState

FAST = settings(max_examples=60, deadline=None)

offsets = st.floats(-300.0, 300.0, allow_nan=False)
speed_diffs = st.floats(-50.0, 50.0, allow_nan=False)


@st.composite
def risk_params(draw: st.DrawFn) -> RiskParams:
    """Parameters over wide but physically sensible ranges."""
    pos = lambda lo, hi: draw(st.floats(lo, hi))  # noqa: E731
    return RiskParams(
        eps_obs=pos(0.1, 10.0),
        eps_hdv=pos(0.1, 10.0),
        xi_x=pos(0.5, 50.0),
        xi_y=pos(0.5, 10.0),
        xi_v0=pos(0.5, 50.0),
        k_v=pos(0.0, 3.0),
        rho=pos(0.25, 4.0),
        lam=draw(st.one_of(st.just(1.0), st.floats(0.25, 4.0))),
        sigma=pos(0.0, 2.0),
        vehicle_length=pos(1.0, 20.0),
        w_s=pos(0.0, 5.0),
        w_d=pos(0.0, 5.0),
    )


# --- hand-computed values -----------------------------------------------------------------


def test_default_values_by_hand() -> None:
    # Defaults: eps 1, xi_x = xi_v0 = 10, xi_y = 2.5, k_v = 1, rho = lam = 1, sigma 0.5, l 5.
    dx, dy, dv = 5.0, 1.0, 3.0  # AV 5 m ahead of a HDV 3 m/s faster
    r_s = 25.0 / 100.0 + 1.0 / 6.25
    expected_s = math.exp(-r_s)
    xi_v = 10.0 + 3.0
    r_d = 25.0 / xi_v**2 + 1.0 / 6.25
    expected_d = math.exp(-r_d) / (1.0 + math.exp(-(5.0 - 0.5 * 5.0)))  # v_rel = +1
    assert float(static_risk(dx, dy)) == pytest.approx(expected_s, rel=1e-14)
    assert float(dynamic_risk(dx, dy, dv)) == pytest.approx(expected_d, rel=1e-14)
    assert float(hybrid_risk(dx, dy, dv)) == pytest.approx(expected_s + expected_d, rel=1e-14)


def test_custom_values_by_hand() -> None:
    p = RiskParams(
        eps_obs=2.0,
        eps_hdv=3.0,
        xi_x=8.0,
        xi_y=2.0,
        xi_v0=6.0,
        k_v=0.5,
        rho=2.0,
        lam=0.5,
        sigma=0.4,
        vehicle_length=4.5,
        w_s=0.3,
        w_d=1.7,
    )
    dx, dy, dv = -6.0, 1.5, -4.0  # AV 6 m behind a HDV 4 m/s slower: v_rel = -1
    r_s = (36.0 / 64.0) ** 2 + (2.25 / 4.0) ** 2
    expected_s = 2.0 * math.exp(-r_s)
    xi_v = 6.0 + 0.5 * 4.0
    r_d = (36.0 / xi_v**2) ** 0.5 + (2.25 / 4.0) ** 0.5  # = 0.75 + 0.75
    # -v_rel * (dx - sigma l v_rel) = (-6 + 0.4 * 4.5) = -4.2
    expected_d = 3.0 * math.exp(-r_d) / (1.0 + math.exp(-4.2))
    assert float(static_risk(dx, dy, p)) == pytest.approx(expected_s, rel=1e-14)
    assert float(dynamic_risk(dx, dy, dv, p)) == pytest.approx(expected_d, rel=1e-14)
    assert float(hybrid_risk(dx, dy, dv, p)) == pytest.approx(
        0.3 * expected_s + 1.7 * expected_d, rel=1e-14
    )


def test_equal_speeds_count_as_slower_hdv() -> None:
    """Eq. (2): v_rel = -1 when v_HDV <= v_AV, so dv = 0 puts the field behind the HDV."""
    expected = math.exp(-9.0 / 100.0) / (1.0 + math.exp(3.0 + 2.5))
    assert float(dynamic_risk(3.0, 0.0, 0.0)) == pytest.approx(expected, rel=1e-14)
    assert float(dynamic_risk(-3.0, 0.0, 0.0)) == pytest.approx(
        math.exp(-0.09) / (1.0 + math.exp(-3.0 + 2.5)), rel=1e-14
    )


def test_k_v_zero_is_the_papers_fixed_width() -> None:
    p = RiskParams(k_v=0.0)
    for dv in (-7.0, 0.5, 12.0):
        v_rel = 1.0 if dv > 0 else -1.0
        expected = math.exp(-(64.0 / 100.0 + 0.25 / 6.25)) / (
            1.0 + math.exp(-v_rel * (8.0 - 2.5 * v_rel))
        )
        assert float(dynamic_risk(8.0, 0.5, dv, p)) == pytest.approx(expected, rel=1e-14)


def test_sigmoid_midpoint_is_shifted_by_sigma_l() -> None:
    """At dx = sigma l v_rel the sigmoid's argument is 0, so R_d is half its envelope."""
    p = RiskParams()
    shift = p.sigma * p.vehicle_length
    for dv, dx in ((4.0, shift), (-4.0, -shift)):
        envelope = math.exp(-(dx * dx / 14.0**2 + 0.0))
        assert float(dynamic_risk(dx, 0.0, dv, p)) == pytest.approx(0.5 * envelope, rel=1e-14)


def test_far_offsets_give_zero_without_warnings() -> None:
    dx = np.array([-1e100, -1e6, 1e6, 1e100])
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with np.errstate(over="raise", invalid="raise", divide="raise"):
            for dv in (-30.0, 30.0):
                assert np.all(dynamic_risk(dx, 0.0, dv) == 0.0)
                assert np.all(hybrid_risk(dx, 1e6, dv) == 0.0)
            assert np.all(static_risk(dx, 0.0) == 0.0)


def test_scalar_inputs_give_0d_arrays() -> None:
    out = hybrid_risk(1.0, 2.0, 3.0)
    assert isinstance(out, np.ndarray) and out.shape == ()


# --- properties ---------------------------------------------------------------------------


@FAST
@given(offsets, offsets, risk_params())
@example(0.0, 0.0, RiskParams())
def test_static_bounds(dx: float, dy: float, p: RiskParams) -> None:
    """0 <= R_s <= eps_obs: r_s is a sum of non-negative powers, so exp(-r_s) is in [0, 1]
    (exactly so in floating point: exp of a non-positive number never exceeds 1)."""
    r = float(static_risk(dx, dy, p))
    assert 0.0 <= r <= p.eps_obs


@FAST
@given(offsets, offsets, speed_diffs, risk_params())
@example(0.0, 0.0, 0.0, RiskParams())
def test_dynamic_bounds(dx: float, dy: float, dv: float, p: RiskParams) -> None:
    """0 <= R_d <= eps_hdv: exp(-r_d) is in [0, 1] and the sigmoid 1 / (1 + e^-z) is in
    (0, 1), so their product with eps_hdv is in [0, eps_hdv]."""
    r = float(dynamic_risk(dx, dy, dv, p))
    assert 0.0 <= r <= p.eps_hdv


@FAST
@given(offsets, offsets, risk_params())
def test_static_is_even(dx: float, dy: float, p: RiskParams) -> None:
    """R_s depends on dx and dy only through dx^2 and dy^2, and (-a)^2 == a^2 exactly in
    IEEE arithmetic, so the field is exactly even in each offset."""
    r = static_risk(dx, dy, p)
    assert static_risk(-dx, dy, p) == r
    assert static_risk(dx, -dy, p) == r
    assert static_risk(-dx, -dy, p) == r


@FAST
@given(st.floats(0.0, 300.0), st.floats(0.0, 300.0), offsets, st.booleans(), risk_params())
def test_static_non_increasing_in_distance(
    a: float, b: float, other: float, flip: bool, p: RiskParams
) -> None:
    """For |a| <= |b|: a^2/xi^2 <= b^2/xi^2, t -> t^rho is increasing for rho > 0 and
    exp(-t) is decreasing, so R_s(a) >= R_s(b), in dx and in dy alike. Checked up to a
    relative band of 1e-12 (pow is not guaranteed monotone to the last ulp)."""
    near, far = sorted((a, b))
    sign = -1.0 if flip else 1.0
    tol = 1e-12 * p.eps_obs
    assert float(static_risk(sign * near, other, p)) >= float(static_risk(far, other, p)) - tol
    assert float(static_risk(other, sign * near, p)) >= float(static_risk(other, far, p)) - tol


@FAST
@given(st.floats(0.0, 300.0), offsets, speed_diffs, risk_params())
def test_dynamic_asymmetry(d: float, dy: float, dv: float, p: RiskParams) -> None:
    """At the same |dx| the envelope exp(-r_d) is equal, and the sigmoid's argument is
    v_rel dx - sigma l. For a faster HDV (v_rel = +1) it is larger at dx = +d (the AV ahead
    of the HDV) than at dx = -d; for a slower or equally fast one (v_rel = -1) the reverse.
    The logistic is increasing, so R_d follows (band 1e-12 for rounding)."""
    ahead = float(dynamic_risk(d, dy, dv, p))  # AV ahead of the HDV
    behind = float(dynamic_risk(-d, dy, dv, p))
    tol = 1e-12 * p.eps_hdv
    if dv > 0:
        assert ahead >= behind - tol
    else:
        assert behind >= ahead - tol


def _sigmoid_factor(dx: float, dv: float, p: RiskParams) -> float:
    """R_d at dy = 0 divided by its envelope eps_hdv exp(-(dx^2/xi_v^2)^lam)."""
    xi_v = p.xi_v0 + p.k_v * abs(dv)
    envelope = p.eps_hdv * math.exp(-((dx * dx / xi_v**2) ** p.lam))
    return float(dynamic_risk(dx, 0.0, dv, p)) / envelope


@FAST
@given(st.floats(-25.0, 25.0), st.floats(-25.0, 25.0), speed_diffs, risk_params())
def test_dynamic_sigmoid_monotone_in_dx(a: float, b: float, dv: float, p: RiskParams) -> None:
    """The sigmoid factor 1 / (1 + exp(-(v_rel dx - sigma l))) is non-decreasing in dx for a
    faster HDV and non-increasing for a slower one (|dx| <= 25 keeps the envelope well above
    underflow, so the division is accurate to a few ulps; band 1e-9)."""
    lo, hi = sorted((a, b))
    p = dataclasses.replace(p, xi_v0=max(p.xi_v0, 10.0), lam=min(p.lam, 1.0))
    s_lo, s_hi = _sigmoid_factor(lo, dv, p), _sigmoid_factor(hi, dv, p)
    if dv > 0:
        assert s_hi >= s_lo - 1e-9
    else:
        assert s_lo >= s_hi - 1e-9


@FAST
@given(offsets, offsets, speed_diffs, risk_params())
def test_hybrid_is_weighted_sum(dx: float, dy: float, dv: float, p: RiskParams) -> None:
    """hybrid = w_s R_s + w_d R_d by definition (the summand of Eq. (15))."""
    expected = p.w_s * float(static_risk(dx, dy, p)) + p.w_d * float(dynamic_risk(dx, dy, dv, p))
    assert float(hybrid_risk(dx, dy, dv, p)) == pytest.approx(expected, rel=1e-15, abs=1e-300)


@FAST
@given(
    st.lists(offsets, min_size=3, max_size=3),
    st.lists(offsets, min_size=4, max_size=4),
    st.lists(speed_diffs, min_size=4, max_size=4),
    risk_params(),
)
def test_broadcasting_matches_scalars(
    dxs: list[float], dys: list[float], dvs: list[float], p: RiskParams
) -> None:
    """Every operation is elementwise, so broadcasting shapes (3, 1), (4,), (1, 4) gives a
    (3, 4) array whose entries are the scalar results (equal up to SIMD rounding)."""
    dx = np.array(dxs).reshape(3, 1)
    dy = np.array(dys)
    dv = np.array(dvs).reshape(1, 4)
    fields = {
        "static": lambda a, b, c: static_risk(a, b, p),
        "dynamic": lambda a, b, c: dynamic_risk(a, b, c, p),
        "hybrid": lambda a, b, c: hybrid_risk(a, b, c, p),
    }
    grid = np.broadcast_arrays(dx, dy, dv)
    for name, fn in fields.items():
        out = fn(dx, dy, dv)
        assert out.shape == (3, 4), name
        scalars = np.array(
            [[float(fn(*(float(g[i, j]) for g in grid))) for j in range(4)] for i in range(3)]
        )
        np.testing.assert_allclose(out, scalars, rtol=1e-14, atol=1e-300, err_msg=name)


# --- risk_map, ego_risk, vehicle_risks ----------------------------------------------------


def _scene(**changes: object) -> TrafficState:
    """Four 4 m lanes, ego in lane 1: own-lane front and rear, two in lane 0, one in lane 2,
    one in lane 3 (two lanes away: never kept)."""
    fields: dict[str, object] = {
        "x": [100.0, 115.0, 88.0, 108.0, 150.0, 97.0, 103.0],
        "y": [4.0, 4.0, 4.2, 0.0, 0.3, 8.0, 12.0],
        "vx": [25.0, 24.0, 27.0, 26.0, 22.0, 25.0, 30.0],
        "lane_count": 4,
    }
    fields.update(changes)
    return TrafficState(**fields)  # type: ignore[arg-type]


def _loop_map(state: TrafficState, xs: np.ndarray, ys: np.ndarray, p: RiskParams) -> np.ndarray:
    kept = select_surrounding(state)
    out = np.zeros((len(ys), len(xs)))
    for j, y in enumerate(ys):
        for i, x in enumerate(xs):
            out[j, i] = sum(
                float(hybrid_risk(x - state.x[k], y - state.y[k], state.vx[k] - state.vx[0], p))
                for k in kept
            )
    return out


def test_scene_selection_is_what_the_tests_assume() -> None:
    assert select_surrounding(_scene()).tolist() == [1, 2, 3, 5]


@pytest.mark.parametrize("p", [RiskParams(), RiskParams(rho=1.7, lam=0.6, k_v=0.4, w_s=0.2)])
def test_risk_map_equals_pointwise_sum(p: RiskParams) -> None:
    state = _scene()
    xs = np.linspace(60.0, 160.0, 41)
    ys = np.linspace(-2.0, 14.0, 17)
    got = risk_map(state, xs, ys, p)
    assert got.shape == (17, 41)
    np.testing.assert_allclose(got, _loop_map(state, xs, ys, p), rtol=1e-12, atol=1e-300)


@st.composite
def scenes(draw: st.DrawFn) -> TrafficState:
    n = draw(st.integers(1, 6))
    xs = draw(st.lists(st.floats(0.0, 120.0), min_size=n + 1, max_size=n + 1))
    ys = draw(st.lists(st.floats(-1.5, 9.5), min_size=n + 1, max_size=n + 1))
    vs = draw(st.lists(st.floats(15.0, 35.0), min_size=n + 1, max_size=n + 1))
    return TrafficState(x=xs, y=ys, vx=vs, lane_count=3, lane_width=4.0)


@settings(max_examples=30, deadline=None)
@given(scenes(), risk_params())
def test_risk_map_equals_pointwise_sum_on_random_scenes(state: TrafficState, p: RiskParams) -> None:
    """The separable form is an exact rewriting, exp(-a - b) = exp(-a) exp(-b): the two
    agree to rounding (1e-12 relative; the absolute floor only covers subnormal results)."""
    xs = np.linspace(state.x[0] - 40.0, state.x[0] + 40.0, 9)
    ys = np.linspace(-2.0, 10.0, 5)
    np.testing.assert_allclose(
        risk_map(state, xs, ys, p), _loop_map(state, xs, ys, p), rtol=1e-12, atol=1e-300
    )


@settings(max_examples=30, deadline=None)
@given(scenes(), risk_params())
def test_ego_risk_is_the_map_at_the_ego(state: TrafficState, p: RiskParams) -> None:
    at_ego = risk_map(state, [state.x[0]], [state.y[0]], p)[0, 0]
    assert ego_risk(state, p) == pytest.approx(at_ego, rel=1e-12, abs=1e-300)
    per = vehicle_risks(state, p)
    assert per.shape == (state.n_vehicles,)
    assert per[0] == 0.0
    assert ego_risk(state, p) == pytest.approx(per.sum(), rel=1e-15, abs=1e-300)


def test_vehicle_not_kept_contributes_nothing() -> None:
    state = _scene()
    xs, ys = np.linspace(60.0, 160.0, 21), np.linspace(-2.0, 14.0, 9)
    base = risk_map(state, xs, ys)
    # Row 6 (lane 3) and row 4 (lane 0, 50 m ahead) are not kept: moving them or changing
    # their speed changes nothing.
    moved = _scene(
        x=[100.0, 115.0, 88.0, 108.0, 140.0, 97.0, 101.0],
        vx=[25.0, 24.0, 27.0, 26.0, 35.0, 25.0, 10.0],
    )
    assert select_surrounding(moved).tolist() == [1, 2, 3, 5]
    assert np.array_equal(risk_map(moved, xs, ys), base)
    without = TrafficState(
        x=np.delete(state.x, [4, 6]),
        y=np.delete(state.y, [4, 6]),
        vx=np.delete(state.vx, [4, 6]),
        lane_count=4,
    )
    np.testing.assert_allclose(risk_map(without, xs, ys), base, rtol=1e-15, atol=0.0)
    per = vehicle_risks(state)
    assert per[4] == 0.0 and per[6] == 0.0 and np.all(per[[1, 2, 3, 5]] > 0.0)


def test_no_kept_vehicle_gives_zero() -> None:
    alone = TrafficState(x=[0.0], y=[4.0], vx=[25.0])
    assert ego_risk(alone) == 0.0
    assert np.array_equal(risk_map(alone, [0.0, 1.0], [4.0]), np.zeros((1, 2)))
    far_lane = TrafficState(x=[0.0, 5.0], y=[0.0, 8.0], vx=[25.0, 25.0])
    assert ego_risk(far_lane) == 0.0
    assert vehicle_risks(far_lane).tolist() == [0.0, 0.0]


def test_risk_map_rejects_non_1d_axes() -> None:
    with pytest.raises(ValueError, match="xs must be a 1-D"):
        risk_map(_scene(), np.zeros((2, 2)), [0.0])


# --- parameter validation -----------------------------------------------------------------

INF = float("inf")

POSITIVE = ["eps_obs", "eps_hdv", "xi_x", "xi_y", "xi_v0", "rho", "lam", "vehicle_length"]
NON_NEGATIVE = ["sigma", "k_v", "w_s", "w_d"]


@pytest.mark.parametrize("name", POSITIVE)
@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), float("inf")])
def test_positive_fields_are_checked(name: str, bad: float) -> None:
    message = "must be a finite number" if bad != bad or bad in (INF, -INF) else "must be > 0.0"
    with pytest.raises(ConfigError, match=rf"RiskParams\.{name}: {message}"):
        RiskParams(**{name: bad})


@pytest.mark.parametrize("name", NON_NEGATIVE)
@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("-inf")])
def test_non_negative_fields_are_checked(name: str, bad: float) -> None:
    message = "must be a finite number" if bad != bad or bad in (INF, -INF) else "must be >= 0.0"
    with pytest.raises(ConfigError, match=rf"RiskParams\.{name}: {message}"):
        RiskParams(**{name: bad})


def test_non_numbers_are_rejected() -> None:
    with pytest.raises(ConfigError, match=r"RiskParams\.xi_x: must be a number, got str '10'"):
        RiskParams(xi_x="10")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match=r"RiskParams\.w_s: must be a number, got bool True"):
        RiskParams(w_s=True)


def test_weights_are_independent_and_zero_allowed() -> None:
    p = RiskParams(w_s=0.0, w_d=7.5, sigma=0.0, k_v=0.0, rho=3, lam=1)
    assert p.w_s == 0.0 and p.w_d == 7.5 and isinstance(p.rho, float)
    assert p.peak == 7.5
