"""Static, dynamic and hybrid risk fields (paper Section III.A, reused in Section VI.A).

Every HDV carries two fields, evaluated at the AV's position:

* the **static field** (Section III.A.1, the display above Eq. (1) and Eq. (1); Eqs. (11)-(12))::

      r_s = (dx^2 / xi_x^2)^rho + (dy^2 / xi_y^2)^rho
      R_s = eps_obs * exp(-r_s)

* the **dynamic field** (Section III.A.2, Eq. (2) and the display after it; Eqs. (13)-(14))::

      xi_v  = xi_v0 + k_v * |dv|
      r_d   = (dx^2 / xi_v^2)^lam + (dy^2 / xi_y^2)^lam
      v_rel = +1 if dv > 0 else -1
      R_d   = eps_hdv * exp(-r_d) / (1 + exp(-v_rel * (dx - sigma * l * v_rel)))

* the **hybrid field**: ``w_s * R_s + w_d * R_d``, the summand of Eq. (15).

Sign conventions (the paper's, kept exactly)::

    dx = x_AV - x_HDV      dy = y_AV - y_HDV      dv = vx_HDV - vx_AV

so ``dx > 0`` means the AV is *ahead* of the HDV and ``dv > 0`` means the HDV is faster.
highway-env's Kinematics observation (``absolute=False``) reports the other vehicle minus
the observer, ``x_HDV - x_AV``: its relative ``x`` and ``y`` are ``-dx`` and ``-dy``, while
its relative ``vx`` equals our ``dv``. Convert before calling these functions.

The paper names ``xi_v`` without defining it; ``xi_v0 + k_v * |dv|`` is our extension, and
``k_v = 0`` gives the paper's fixed-width formula. Section VI.A writes the exponents as
``(dx / xi)^(2 rho)``, which is undefined for negative ``dx`` and non-integer ``2 rho``; we
use Section III.A's ``(dx^2 / xi^2)^rho``, which agrees wherever both are defined.

What the sigmoid does: its argument simplifies to ``v_rel * dx - sigma * l`` (because
``v_rel^2 = 1``). For a faster HDV (``v_rel = +1``) it rises with ``dx``: the field lies
ahead of the HDV, where it is about to catch up with the AV, and reaches one half at
``dx = sigma * l``. For a slower or equally fast HDV (``v_rel = -1``) it is mirrored: the
field lies behind the HDV, where the AV closes in on it.

`risk_map` uses the separability of both fields: for one HDV each term is a function of
``dx`` times a function of ``dy`` (the sigmoid depends on ``dx`` only), so a grid of
``len(ys) x len(xs)`` points is an outer product, and the sum over HDVs is one matrix
product. See ``docs/risk_field.md`` for the choice of defaults.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from marl_ribppo.config import check_bounds, param
from marl_ribppo.selection import (
    DEFAULT_SELECTION,
    SelectionParams,
    keep_surrounding,
    select_surrounding,
)
from marl_ribppo.state import TrafficBatch, TrafficState

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class RiskParams:
    """Parameters of the static, dynamic and hybrid fields (Section III.A).

    The paper publishes no values; the defaults are ours and ``docs/risk_field.md`` gives
    the reasoning. With them one HDV's hybrid field is of order one next to it (it peaks
    near 1.6 about 4-5 m from the HDV's centre), about 0.08 at the centre of an adjacent
    lane, and below 1e-4 two lanes away or, at equal speeds, 40 m away. The 10-sample
    lane-change sum of Eq. (15) reaches 2.5, the threshold that Fig. 7 suggests, at centre
    distances from about 9 m (equal speeds) to about 29 m (closing at 10 m/s).
    """

    eps_obs: float = param(1.0, lo=0.0, lo_open=True, unit="risk")
    """Peak of the static field, ``varepsilon_obs`` [risk units]: R_s at dx = dy = 0."""
    eps_hdv: float = param(1.0, lo=0.0, lo_open=True, unit="risk")
    """Peak of the dynamic field, ``varepsilon_HDV`` [risk units], before the sigmoid."""
    xi_x: float = param(10.0, lo=0.0, lo_open=True, unit="m")
    """Longitudinal reach of the static field [m]: R_s falls to eps_obs/e at |dx| = xi_x."""
    xi_y: float = param(2.5, lo=0.0, lo_open=True, unit="m")
    """Lateral reach of both fields [m]: they fall by a factor e at |dy| = xi_y."""
    xi_v0: float = param(10.0, lo=0.0, lo_open=True, unit="m")
    """Longitudinal reach of the dynamic field at zero speed difference [m]."""
    k_v: float = param(1.0, lo=0.0, unit="s")
    """Growth of the dynamic reach with |dv| [s]: xi_v = xi_v0 + k_v |dv| (0: the paper's)."""
    rho: float = param(1.0, lo=0.0, lo_open=True)
    """Shape exponent of the static field [-]: 1 is Gaussian, larger is flatter-topped."""
    lam: float = param(1.0, lo=0.0, lo_open=True)
    """Shape exponent of the dynamic field, the paper's lambda [-] (not GAE's lambda)."""
    sigma: float = param(0.5, lo=0.0)
    """Weight of the vehicle length in the sigmoid's shift [-]: midpoint at dx = sigma l v_rel."""
    vehicle_length: float = param(5.0, lo=0.0, lo_open=True, unit="m")
    """Vehicle length l in the sigmoid's shift [m] (highway-env's default car length)."""
    w_s: float = param(1.0, lo=0.0)
    """Weight of the static field in the hybrid field and in Eq. (15) [-]."""
    w_d: float = param(1.0, lo=0.0)
    """Weight of the dynamic field in the hybrid field and in Eq. (15) [-]."""

    def __post_init__(self) -> None:
        check_bounds(self, "RiskParams")

    @property
    def peak(self) -> float:
        """Upper bound of one HDV's hybrid field: ``w_s * eps_obs + w_d * eps_hdv``."""
        return self.w_s * self.eps_obs + self.w_d * self.eps_hdv

    def dynamic_reach(self, dv: ArrayLike) -> FloatArray:
        """``xi_v = xi_v0 + k_v * |dv|`` [m] for speed differences ``dv`` [m/s]."""
        return self.xi_v0 + self.k_v * np.abs(np.asarray(dv, dtype=np.float64))


DEFAULT_RISK = RiskParams()


def _power(q: FloatArray, p: float) -> FloatArray:
    # q ** 1.0 == q exactly; skipping the pow call keeps the common Gaussian case fast.
    return q if p == 1.0 else np.power(q, p)


def _decay(d: FloatArray, reach: FloatArray | float, p: float) -> FloatArray:
    """``exp(-(d^2 / reach^2)^p)``, one factor of a separable field."""
    q = (d * d) / (np.asarray(reach) ** 2)
    return np.exp(-_power(q, p))


def logistic(z: ArrayLike) -> FloatArray:
    """``1 / (1 + exp(-z))`` without overflow: only ``exp(-|z|)`` is ever evaluated."""
    z = np.asarray(z, dtype=np.float64)
    e = np.exp(-np.abs(z))
    return np.where(z >= 0, 1.0 / (1.0 + e), e / (1.0 + e))


def _relative_sign(dv: FloatArray) -> FloatArray:
    """``v_rel`` of Eq. (2): +1 when the HDV is strictly faster than the AV, else -1."""
    return np.where(dv > 0, 1.0, -1.0)


def _sigmoid(dx: FloatArray, v_rel: FloatArray, params: RiskParams) -> FloatArray:
    """The dynamic field's ``1 / (1 + exp(-v_rel (dx - sigma l v_rel)))``.

    Since ``v_rel^2 = 1`` the exponent's argument is ``-(v_rel dx - sigma l)``.
    """
    return logistic(v_rel * dx - params.sigma * params.vehicle_length)


def static_risk(dx: ArrayLike, dy: ArrayLike, params: RiskParams = DEFAULT_RISK) -> FloatArray:
    """Static field ``R_s`` (Section III.A.1, Eq. (1)) at offsets ``dx = x_AV - x_HDV``,
    ``dy = y_AV - y_HDV`` [m]; broadcasts, returns an array (0-d for scalar inputs)."""
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    r_s = _power(dx * dx / params.xi_x**2, params.rho) + _power(
        dy * dy / params.xi_y**2, params.rho
    )
    return np.asarray(params.eps_obs * np.exp(-r_s))


def dynamic_risk(
    dx: ArrayLike, dy: ArrayLike, dv: ArrayLike, params: RiskParams = DEFAULT_RISK
) -> FloatArray:
    """Dynamic field ``R_d`` (Section III.A.2, Eq. (2)) at offsets ``dx``, ``dy`` [m] and
    speed difference ``dv = vx_HDV - vx_AV`` [m/s]; broadcasts, returns an array."""
    dx = np.asarray(dx, dtype=np.float64)
    dy = np.asarray(dy, dtype=np.float64)
    dv = np.asarray(dv, dtype=np.float64)
    xi_v = params.dynamic_reach(dv)
    r_d = _power(dx * dx / (xi_v * xi_v), params.lam) + _power(dy * dy / params.xi_y**2, params.lam)
    return np.asarray(params.eps_hdv * np.exp(-r_d) * _sigmoid(dx, _relative_sign(dv), params))


def hybrid_risk(
    dx: ArrayLike, dy: ArrayLike, dv: ArrayLike, params: RiskParams = DEFAULT_RISK
) -> FloatArray:
    """Hybrid field ``w_s R_s + w_d R_d`` (the summand of Eq. (15)); broadcasts."""
    return np.asarray(
        params.w_s * static_risk(dx, dy, params) + params.w_d * dynamic_risk(dx, dy, dv, params)
    )


def _as_axis(name: str, values: ArrayLike) -> FloatArray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim != 1:
        raise ValueError(
            f"risk_map: {name} must be a 1-D array of coordinates, got shape {arr.shape}"
        )
    return arr


def risk_map(
    state: TrafficState,
    xs: ArrayLike,
    ys: ArrayLike,
    params: RiskParams = DEFAULT_RISK,
    selection: SelectionParams = DEFAULT_SELECTION,
    kept: NDArray[np.int64] | None = None,
) -> FloatArray:
    """Hybrid field over a grid of road positions, shape ``(len(ys), len(xs))``.

    ``xs`` and ``ys`` are 1-D absolute road coordinates [m]. Entry ``[j, i]`` is the sum,
    over the HDVs that `select_surrounding` keeps for the ego where it actually is, of the
    hybrid field felt by an AV standing at ``(xs[i], ys[j])`` with the ego's speed ``vx[0]``.

    Separability: for HDV ``k`` the static term is ``a_k(x) b_k(y)`` and the dynamic term
    ``c_k(x) d_k(y)`` (the sigmoid and ``xi_v`` depend on ``dx`` and ``dv`` only). Stacking
    the factors of all kept HDVs gives matrices ``A, C`` of shape (K, nx) and ``B, D`` of
    shape (K, ny), and the map is ``B.T @ A + D.T @ C`` (one product when ``rho == lam``,
    since then ``B == D``). No loop over grid points or vehicles. ``kept`` is the
    selection's result when the caller already has it (then ``selection`` is not used).
    """
    xs = _as_axis("xs", xs)
    ys = _as_axis("ys", ys)
    if kept is None:
        kept = select_surrounding(state, selection)
    if kept.size == 0:
        return np.zeros((ys.shape[0], xs.shape[0]))
    p = params
    dx = xs[None, :] - state.x[kept][:, None]  # (K, nx): x_AV - x_HDV
    dy = ys[None, :] - state.y[kept][:, None]  # (K, ny): y_AV - y_HDV
    dv = state.vx[kept] - state.vx[0]  # (K,): vx_HDV - vx_AV
    xi_v = p.dynamic_reach(dv)[:, None]
    static_x = (p.w_s * p.eps_obs) * _decay(dx, p.xi_x, p.rho)
    dynamic_x = (
        (p.w_d * p.eps_hdv) * _decay(dx, xi_v, p.lam) * _sigmoid(dx, _relative_sign(dv)[:, None], p)
    )
    static_y = _decay(dy, p.xi_y, p.rho)
    if p.rho == p.lam:
        return np.asarray(static_y.T @ (static_x + dynamic_x))
    dynamic_y = _decay(dy, p.xi_y, p.lam)
    return np.asarray(static_y.T @ static_x + dynamic_y.T @ dynamic_x)


def vehicle_risks(
    state: TrafficState,
    params: RiskParams = DEFAULT_RISK,
    selection: SelectionParams = DEFAULT_SELECTION,
    kept: NDArray[np.int64] | None = None,
) -> FloatArray:
    """Each vehicle's hybrid field at the ego, shape ``(n_vehicles,)``, indexed by state row.

    Entry 0 (the ego itself) and the entries of HDVs that `select_surrounding` drops are 0.
    ``kept`` is the selection's result when the caller already has it (then ``selection``
    is not used).
    """
    out = np.zeros(state.n_vehicles)
    if kept is None:
        kept = select_surrounding(state, selection)
    if kept.size:
        out[kept] = hybrid_risk(
            state.x[0] - state.x[kept],
            state.y[0] - state.y[kept],
            state.vx[kept] - state.vx[0],
            params,
        )
    return out


def vehicle_risks_batch(
    batch: TrafficBatch,
    params: RiskParams = DEFAULT_RISK,
    keep: NDArray[np.bool_] | None = None,
    selection: SelectionParams = DEFAULT_SELECTION,
) -> FloatArray:
    """`vehicle_risks` of every scene of ``batch`` at once, shape (B, N).

    ``keep`` is `marl_ribppo.selection.keep_surrounding`'s mask when the caller has it.
    The field is evaluated elementwise on every column and kept where the mask is, so each
    entry is the float `vehicle_risks` gives for that scene alone, and a row's sum is
    `ego_risk`'s.
    """
    if keep is None:
        keep = keep_surrounding(batch, selection)
    field = hybrid_risk(
        batch.x[:, :1] - batch.x,
        batch.y[:, :1] - batch.y,
        batch.vx - batch.vx[:, :1],
        params,
    )
    out: FloatArray = np.where(keep, field, 0.0)
    return out


def ego_risk(
    state: TrafficState,
    params: RiskParams = DEFAULT_RISK,
    selection: SelectionParams = DEFAULT_SELECTION,
) -> float:
    """Hybrid field at the ego's own position, summed over the kept HDVs (0.0 if none)."""
    return float(vehicle_risks(state, params, selection).sum())
