"""Compiled kernels of `marl_ribppo.sim.batch.BatchSim`'s frame, with numba, bit for bit.

Two parts of a frame are loops over vehicle pairs that numpy runs as many small array
operations: the collision step (`BatchSim._collide`: highway-env's spherical pre-check and
separating axis test of every pair ``i < j``) and the neighbour search (`BatchSim._neighbours`:
each vehicle's leader and follower on every lane). Here they are one compiled loop each,
over scenes, pairs and lanes, that evaluates the same floating-point operations in the same
order as the numpy code (sums, products, ``sqrt``, comparisons; no transcendental
function, whose vectorised numpy kernels may round differently from a compiled scalar
one): the results are the numpy path's to the last bit, which
`tests/sim/test_kernels.py` checks on perturbed scenes of every family and through whole
episodes. The trigonometry of a frame stays in numpy.

Which path runs (`backend_name`): numba's when it is importable (``pip install
"marl-ribppo[fast]"``), numpy's otherwise. The environment variable ``MARL_RIBPPO_KERNELS``
forces one: ``numpy``, or ``numba`` (if numba is missing or fails to compile, one warning
says so and numpy runs). Both give the same trajectories, so records do not name the path;
`marl-ribppo bench env` prints and writes it.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable
from typing import Any

import numpy as np

ENV_VAR = "MARL_RIBPPO_KERNELS"
CHOICES = ("auto", "numpy", "numba")

_CX = np.array([-1.0, -1.0, 1.0, 1.0])
_CY = np.array([-1.0, 1.0, 1.0, -1.0])
_NEXT = np.array([1, 2, 3, 0])


def _collide(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    x: Any,
    y: Any,
    c: Any,
    s: Any,
    speeds: Any,
    length: Any,
    width: Any,
    diagonal: Any,
    pi: Any,
    pj: Any,
    dt: float,
    crashed: Any,
    impact_x: Any,
    impact_y: Any,
    has_impact: Any,
) -> None:
    """`BatchSim._collide` in place: ``crashed`` and the impulses updated pair by pair."""
    ax = np.empty(4)
    ay = np.empty(4)
    bx = np.empty(4)
    by = np.empty(4)
    nxs = np.empty(8)
    nys = np.empty(8)
    for b in range(x.shape[0]):
        for p in range(pi.shape[0]):
            i = pi[p]
            j = pj[p]
            dx = x[b, j] - x[b, i]
            dy = y[b, j] - y[b, i]
            reach = (diagonal[b, i] + diagonal[b, j]) / 2 + speeds[b, i] * dt
            if np.sqrt(dx * dx + dy * dy) > reach:
                continue
            for k in range(4):  # rectangle_corners
                px = _CX[k] * (length[b, i] / 2)
                py = _CY[k] * (width[b, i] / 2)
                ax[k] = c[b, i] * px + -s[b, i] * py + x[b, i]
                ay[k] = s[b, i] * px + c[b, i] * py + y[b, i]
                px = _CX[k] * (length[b, j] / 2)
                py = _CY[k] * (width[b, j] / 2)
                bx[k] = c[b, j] * px + -s[b, j] * py + x[b, j]
                by[k] = s[b, j] * px + c[b, j] * py + y[b, j]
            for k in range(4):  # edge normals of A, then of B
                k2 = _NEXT[k]
                nx = -ay[k2] + ay[k]
                ny = ax[k2] - ax[k]
                norm = np.sqrt(nx * nx + ny * ny)
                nxs[k] = nx / norm
                nys[k] = ny / norm
                nx = -by[k2] + by[k]
                ny = bx[k2] - bx[k]
                norm = np.sqrt(nx * nx + ny * ny)
                nxs[4 + k] = nx / norm
                nys[4 + k] = ny / norm
            dax = speeds[b, i] * c[b, i] * dt
            day = speeds[b, i] * s[b, i] * dt
            dbx = speeds[b, j] * c[b, j] * dt
            dby = speeds[b, j] * s[b, j] * dt
            inter = True
            will = True
            best = 0
            best_abs = np.inf
            for a in range(8):
                nx = nxs[a]
                ny = nys[a]
                min_a = np.inf
                max_a = -np.inf
                min_b = np.inf
                max_b = -np.inf
                for k in range(4):
                    pa = ax[k] * nx + ay[k] * ny
                    pb = bx[k] * nx + by[k] * ny
                    min_a = min(min_a, pa)
                    max_a = max(max_a, pa)
                    min_b = min(min_b, pb)
                    max_b = max(max_b, pb)
                gap = min_b - max_a if min_a < min_b else min_a - max_b
                if gap > 0:
                    inter = False
                vp = nx * (dax - dbx) + ny * (day - dby)
                if vp < 0:
                    min_a = min_a + vp
                else:
                    max_a = max_a + vp
                swept = min_b - max_a if min_a < min_b else min_a - max_b
                if swept > 0:
                    will = False
                if abs(swept) < best_abs:  # the first axis attaining the minimum
                    best_abs = abs(swept)
                    best = a
            if inter:
                crashed[b, i] = True
                crashed[b, j] = True
            if will:
                cdx = (ax[0] + ax[1] + ax[2] + ax[3]) / 4 - (bx[0] + bx[1] + bx[2] + bx[3]) / 4
                cdy = (ay[0] + ay[1] + ay[2] + ay[3]) / 4 - (by[0] + by[1] + by[2] + by[3]) / 4
                bnx = nxs[best]
                bny = nys[best]
                if cdx * bnx + cdy * bny > 0:
                    tx = best_abs * bnx
                    ty = best_abs * bny
                else:
                    tx = best_abs * -bnx
                    ty = best_abs * -bny
                impact_x[b, i] = tx / 2
                impact_y[b, i] = ty / 2
                impact_x[b, j] = -tx / 2
                impact_y[b, j] = -ty / 2
                has_impact[b, i] = True
                has_impact[b, j] = True


def _neighbours(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    x: Any,
    y: Any,
    lane_y: Any,
    half_band: float,
    x_low: float,
    x_high: float,
    front: Any,
    rear: Any,
) -> None:
    """`BatchSim._neighbours` into ``front`` and ``rear`` (B, N, L): the nearest other
    vehicle on the lane at or ahead (the last row on a tie) and behind (the first)."""
    n = x.shape[1]
    for b in range(x.shape[0]):
        for lane in range(lane_y.shape[0]):
            for k in range(n):
                best_f = -1
                best_r = -1
                xs = x[b, k]
                for o in range(n):
                    if o == k:
                        continue
                    xo = x[b, o]
                    if not (abs(y[b, o] - lane_y[lane]) <= half_band and x_low <= xo < x_high):
                        continue
                    if xs <= xo:
                        if best_f < 0 or xo <= x[b, best_f]:
                            best_f = o
                    elif best_r < 0 or xo > x[b, best_r]:
                        best_r = o
                front[b, k, lane] = best_f
                rear[b, k, lane] = best_r


class Kernels:
    """The compiled kernels (`load` builds them)."""

    def __init__(self, collide: Callable[..., None], neighbours: Callable[..., None]) -> None:
        self.collide = collide
        self.neighbours = neighbours


_LOADED: dict[str, Kernels | None] = {}


def requested() -> str:
    """The path ``MARL_RIBPPO_KERNELS`` asks for (``auto`` when unset); an unknown value
    is one `ValueError` naming the variable and the choices."""
    value = os.environ.get(ENV_VAR, "auto").strip().lower() or "auto"
    if value not in CHOICES:
        raise ValueError(f"{ENV_VAR}={value!r}: expected one of {', '.join(CHOICES)}")
    return value


def load() -> Kernels | None:
    """The compiled kernels, or None for the numpy path (see the module docstring)."""
    want = requested()
    if want in _LOADED:
        return _LOADED[want]
    kernels: Kernels | None = None
    if want != "numpy":
        try:
            import numba
        except ImportError:
            if want == "numba":
                warnings.warn(
                    f"{ENV_VAR}=numba, but numba is not installed "
                    '(pip install "marl-ribppo[fast]"); the numpy kernels run',
                    RuntimeWarning,
                    stacklevel=2,
                )
        else:
            try:
                jit = numba.njit(cache=True, nogil=True)
                kernels = Kernels(jit(_collide), jit(_neighbours))
                _warm_up(kernels)
            except Exception as exc:  # any build failure: the numpy path
                warnings.warn(
                    f"numba could not compile the simulator's kernels ({type(exc).__name__}: "
                    f"{exc}); the numpy kernels run",
                    RuntimeWarning,
                    stacklevel=2,
                )
                kernels = None
    _LOADED[want] = kernels
    return kernels


def _warm_up(kernels: Kernels) -> None:
    """Compile both kernels now (on two touching vehicles), so a failure shows at load."""
    z = np.zeros((1, 2))
    x = np.array([[0.0, 1.0]])
    one = np.ones((1, 2))
    pairs = (np.array([0]), np.array([1]))
    kernels.collide(
        x, z, one, z.copy(), z, 5 * one, 2 * one, 5.4 * one, *pairs, 0.1,
        np.zeros((1, 2), bool), z.copy(), z.copy(), np.zeros((1, 2), bool),
    )  # fmt: skip
    kernels.neighbours(
        x, z, np.zeros(1), 3.0, -5.0, 100.0, np.zeros((1, 2, 1), np.int64),
        np.zeros((1, 2, 1), np.int64),
    )  # fmt: skip


def backend_name() -> str:
    """``"numba X.Y.Z"`` or ``"numpy"``: the path `BatchSim` takes in this process."""
    if load() is None:
        return "numpy"
    import numba

    return f"numba {numba.__version__}"
