"""Compiled kernels of `marl_ribppo.sim.batch.BatchSim`'s frame, with numba, bit for bit.

A frame at small batch sizes is many numpy operations on arrays of a few elements, where
the call overhead is the cost. Here the loops are compiled, over scenes, vehicles, pairs
and lanes, evaluating the same floating-point operations in the same order as the numpy
code (sums, products, quotients, ``sqrt``, comparisons):

- the collision step (`BatchSim._collide`: highway-env's spherical pre-check and the
  separating axis test of every pair ``i < j``, the impulses in pair order);
- the neighbour search (`BatchSim._neighbours`: each vehicle's leader and follower on
  every lane);
- `BatchSim._act` but its transcendental functions: the IDM terms' gathers and bases
  (`_idm_bases`), then numpy's ``power`` on those arrays, then IDM (`_idm_finish`), MOBIL,
  the row-by-row abort of lane changes and the accelerations by mode (`_decide`), then the
  lane controller (`steering_control`) in three compiled pieces around numpy's ``arcsin``,
  ``arcsin`` and ``arctan(2 tan(.))`` (`_lateral_command`, `_heading_command`,
  `_steering_finish`);
- `BatchSim._step` around the bicycle model's trigonometry: the speed caps and a wreck's
  braking (`_step_clip`), numpy's ``arctan(tan(.) / 2)``, ``cos`` and ``sin``, then the
  Euler step, the pending impulses and `closest_lane` (`_step_move`).

The transcendental functions (``power``, the trigonometry of the lane controller and of
the bicycle model, the frame's ``cos`` / ``sin``) stay in numpy, whose vectorised kernels
may round differently from a compiled scalar ``libm`` call; ``remainder`` (`wrap_to_pi`)
is exact arithmetic, and numba's gives numpy's bits. So the results are the numpy
path's to the last bit, which `tests/sim/test_kernels.py` checks on perturbed scenes and
through whole episodes of every family.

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

NOT_ZERO = 1e-2  # marl_ribppo.sim.batch.NOT_ZERO_EPS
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


def _idm_bases(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    x: Any,
    speeds: Any,
    c: Any,
    s: Any,
    seen_idm: Any,
    idm_speed: Any,
    target_speed: Any,
    front: Any,
    rear: Any,
    lane: Any,
    a_max: Any,
    a_min: Any,
    d0: Any,
    t_wanted: Any,
    speed_limit: float,
    ego_rows: Any,
    lead_rows: Any,
    base_speed: Any,
    base_gap: Any,
) -> None:
    """The first half of `BatchSim._act`'s IDM terms: for each reasoning row k, its ``6 +
    L`` (ego, leader) pairs (`BatchSim._act`'s ``ego`` and ``lead`` columns) into
    ``ego_rows`` and ``lead_rows``, and the two bases that `idm_acceleration` raises to a
    power, ``max(v, 0) / |not_zero(v0)|`` and ``d* / not_zero(gap)``, into ``base_speed``
    and ``base_gap`` (each B, N, 6 + L).

    ``seen_idm[b, e]``: vehicle e drives by IDM, so rows at or after it see its IDM speed;
    the rest see ``target_speed`` as the frame began. Rows -1 (no vehicle) read row 0, as
    numpy's gathers do; `_idm_finish` zeroes those terms.
    """
    n = x.shape[1]
    lanes = front.shape[2]
    for b in range(x.shape[0]):
        for k in range(n):
            ab = -a_max[b, k] * a_min[b, k]
            root = 2 * np.sqrt(ab)
            own = lane[b, k]
            for col in range(6 + lanes):
                if col < 4:  # the new follower behind the new leader / behind this vehicle
                    cand = own - 1 if col % 2 == 0 else own + 1
                    cand = min(max(cand, 0), lanes - 1)
                    e = rear[b, k, cand]
                    f = front[b, k, cand] if col < 2 else k
                elif col < 6:  # the old follower behind this vehicle / behind the old leader
                    e = rear[b, k, own]
                    f = k if col == 4 else front[b, k, own]
                else:  # this vehicle behind its leader on lane col - 6
                    e = k
                    f = front[b, k, col - 6]
                ego_rows[b, k, col] = e
                lead_rows[b, k, col] = f
                e0 = max(e, 0)
                f0 = max(f, 0)
                speed = speeds[b, e0]
                seen = idm_speed[b, e0] if (e0 <= k and seen_idm[b, e0]) else target_speed[b, e0]
                v0 = min(max(seen, 0.0), speed_limit)
                if not abs(v0) > NOT_ZERO:  # highway-env's utils.not_zero
                    v0 = NOT_ZERO if v0 >= 0 else -NOT_ZERO
                base_speed[b, k, col] = max(speed, 0.0) / abs(v0)
                speed_f = speeds[b, f0]
                ce = c[b, e0]
                se = s[b, e0]
                dv = (speed * ce - speed_f * c[b, f0]) * ce + (speed * se - speed_f * s[b, f0]) * se
                gap = x[b, f0] - x[b, e0]
                d_star = d0[b, k] + speed * t_wanted[b, k] + speed * dv / root
                if not abs(gap) > NOT_ZERO:
                    gap = NOT_ZERO if gap >= 0 else -NOT_ZERO
                base_gap[b, k, col] = d_star / gap


def _idm_finish(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    power_speed: Any,
    power_gap: Any,
    ego_rows: Any,
    lead_rows: Any,
    a_max: Any,
    acc_all: Any,
) -> None:
    """The second half: ``a_max (1 - power_speed) - a_max power_gap`` (the interaction
    term only with a leader), 0 without an ego vehicle, into ``acc_all`` (B, N, 6 + L)."""
    for b in range(power_speed.shape[0]):
        for k in range(power_speed.shape[1]):
            for col in range(power_speed.shape[2]):
                if ego_rows[b, k, col] < 0:
                    acc_all[b, k, col] = 0.0
                    continue
                acc = a_max[b, k] * (1 - power_speed[b, k, col])
                if lead_rows[b, k, col] >= 0:
                    acc = acc - a_max[b, k] * power_gap[b, k, col]
                acc_all[b, k, col] = acc


def _decide(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    acc_all: Any,
    x: Any,
    y: Any,
    speeds: Any,
    c: Any,
    s: Any,
    lane: Any,
    old_target: Any,
    timer: Any,
    idm: Any,
    alive: Any,
    mode: Any,
    target_speed: Any,
    held_acceleration: Any,
    enable: Any,
    acc_max: Any,
    a_max: Any,
    a_min: Any,
    d0: Any,
    t_wanted: Any,
    politeness: Any,
    min_gain: Any,
    max_braking: Any,
    lane_y: Any,
    lane_width: float,
    x_high: float,
    delay: float,
    min_speed: float,
    kp_a: float,
    dt: float,
    target_out: Any,
    acceleration: Any,
) -> None:
    """The rest of `BatchSim._act` but the steering: ``change_lane_policy`` (MOBIL for the
    rows whose timer has run out, which resets ``timer`` in place; the abort of a lane
    change, row after row) into ``target_out``, then each row's acceleration by its mode,
    with the speed floor, into ``acceleration``."""
    n = x.shape[1]
    lanes = lane_y.shape[0]
    for b in range(x.shape[0]):
        any_changing = False
        for k in range(n):
            own = lane[b, k]
            target_out[b, k] = old_target[b, k]
            deciding = idm[b, k] and enable[b, k]
            if deciding and own != old_target[b, k]:
                any_changing = True
            if not (deciding and own == old_target[b, k] and timer[b, k] > delay):
                continue
            timer[b, k] = 0.0
            moving = not (abs(speeds[b, k]) < min_speed)
            self_acc = acc_all[b, k, 6 + own]
            old_a = acc_all[b, k, 4]
            old_pred = acc_all[b, k, 5]
            for side in range(2):  # left, then right: a right change that passes wins
                cand = own - 1 if side == 0 else own + 1
                exists = 0 <= cand < lanes
                clipped = min(max(cand, 0), lanes - 1)
                lateral = y[b, k] - lane_y[clipped]
                reachable = abs(lateral) <= 2 * lane_width and 0 <= x[b, k] < x_high
                if not (exists and reachable and moving):
                    continue
                new_a = acc_all[b, k, side]
                new_pred = acc_all[b, k, 2 + side]
                if new_pred < -max_braking[b, k]:
                    continue
                self_pred = acc_all[b, k, 6 + clipped]
                jerk = (
                    self_pred - self_acc + politeness[b, k] * (new_pred - new_a + old_pred - old_a)
                )
                if jerk < min_gain[b, k]:
                    continue
                target_out[b, k] = cand
        if any_changing:  # row by row: a row sees the rows before it decided, after it not
            for k in range(n):
                own = lane[b, k]
                target = old_target[b, k]
                if not (idm[b, k] and enable[b, k] and own != target):
                    continue
                root = 2 * np.sqrt(-a_max[b, k] * a_min[b, k])
                for o in range(n):
                    current = target_out[b, o] if o < k else old_target[b, o]
                    if o == k or lane[b, o] == target or current != target:
                        continue
                    dv = (speeds[b, k] * c[b, k] - speeds[b, o] * c[b, o]) * c[b, k] + (
                        speeds[b, k] * s[b, k] - speeds[b, o] * s[b, o]
                    ) * s[b, k]
                    d_star = d0[b, k] + speeds[b, k] * t_wanted[b, k] + speeds[b, k] * dv / root
                    dist = x[b, o] - x[b, k]
                    if 0 < dist < d_star:
                        target_out[b, k] = own  # abort: the target lane is taken ahead
                        break
        for k in range(n):
            own = lane[b, k]
            target = target_out[b, k]
            acc_lane = acc_all[b, k, 6 + own]
            acc_target = acc_all[b, k, 6 + target]
            acc_idm = acc_target if (own != target and acc_target < acc_lane) else acc_lane
            acc_idm = min(max(acc_idm, -acc_max[b, k]), acc_max[b, k])
            if mode[b, k] == 0:  # IDM
                action = acc_idm
            elif mode[b, k] == 1:  # TRACK
                action = kp_a * (target_speed[b, k] - speeds[b, k])
            else:
                action = held_acceleration[b, k]
            floor = -speeds[b, k] / dt
            if action < floor:
                action = floor
            acceleration[b, k] = action if alive[b, k] else 0.0


# numpy's ``maximum(a, b)`` is ``a if a > b else b`` and ``minimum(a, b)`` ``a if a < b
# else b`` (on a tie, signed zeros included, the second argument): the kernels below write
# ``np.clip`` and the two that way, inline.


def _step_clip(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    speeds: Any,
    acceleration: Any,
    steering: Any,
    crashed: Any,
    dt: float,
    max_speed: float,
    min_speed: float,
    wreck_deceleration: float,
    acc_out: Any,
    steer_out: Any,
) -> None:
    """`BatchSim._step`'s clipping of the actions: the speed caps, then a wreck's braking
    and zero steering."""
    n_scenes, n = speeds.shape
    for b in range(n_scenes):
        for k in range(n):
            v = speeds[b, k]
            acc = acceleration[b, k]
            over = v > max_speed
            cap = 1.0 * (max_speed - v)
            if over and cap < acc:
                acc = cap
            low = 1.0 * (min_speed - v)
            if (not over) and v < min_speed and low > acc:
                acc = low
            if crashed[b, k]:
                stop = (v if v > 0.0 else 0.0) / dt
                acc = -(stop if stop < wreck_deceleration else wreck_deceleration)
                steer_out[b, k] = 0.0
            else:
                steer_out[b, k] = steering[b, k]
            acc_out[b, k] = acc


def _step_move(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    x: Any,
    y: Any,
    heading: Any,
    speeds: Any,
    acceleration: Any,
    cos_course: Any,
    sin_course: Any,
    sin_beta: Any,
    length: Any,
    dt: float,
    has_impact: Any,
    impact_x: Any,
    impact_y: Any,
    crashed: Any,
    lane_y: Any,
    road_length: float,
    pi: float,
    x_out: Any,
    y_out: Any,
    heading_out: Any,
    speed_out: Any,
    crashed_out: Any,
    lane_out: Any,
) -> None:
    """The rest of `BatchSim._step` once numpy has the bicycle model's trigonometry: the
    Euler step, a pending impulse's shift and wreck, and `closest_lane`."""
    n_scenes, n = x.shape
    lanes = lane_y.shape[0]
    two_pi = 2 * pi
    for b in range(n_scenes):
        for k in range(n):
            v = speeds[b, k]
            nx = x[b, k] + v * cos_course[b, k] * dt
            ny = y[b, k] + v * sin_course[b, k] * dt
            h = heading[b, k] + v * sin_beta[b, k] / (length[b, k] / 2) * dt
            speed_out[b, k] = v + acceleration[b, k] * dt
            hit = has_impact[b, k]
            if hit:
                nx = nx + impact_x[b, k]
                ny = ny + impact_y[b, k]
            x_out[b, k] = nx
            y_out[b, k] = ny
            heading_out[b, k] = h
            crashed_out[b, k] = crashed[b, k] or hit
            angle = abs(np.remainder(h - 0.0 + pi, two_pi) - pi)
            ahead = nx - road_length
            ahead = ahead if ahead > 0.0 else 0.0
            behind = 0.0 - nx
            behind = behind if behind > 0.0 else 0.0
            best = 0
            best_dist = 0.0
            for lane in range(lanes):
                dist = abs(ny - lane_y[lane]) + ahead + behind + 1.0 * angle
                if lane == 0 or dist < best_dist:
                    best, best_dist = lane, dist
            lane_out[b, k] = best


def _lateral_command(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    y: Any,
    target_y: Any,
    speeds: Any,
    kp_lateral: float,
    not_zero: float,
    nz_out: Any,
    sine_out: Any,
) -> None:
    """`steering_control` up to its first ``arcsin``: ``not_zero(v)`` and the clipped sine
    of the heading command."""
    n_scenes, n = y.shape
    for b in range(n_scenes):
        for k in range(n):
            v = speeds[b, k]
            nz = v if abs(v) > not_zero else (not_zero if v >= 0 else -not_zero)
            command = -kp_lateral * (y[b, k] - target_y[b, k])
            nz_out[b, k] = nz
            sine = command / nz
            sine = sine if sine > -1.0 else -1.0
            sine_out[b, k] = sine if sine < 1.0 else 1.0


def _heading_command(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    heading_command: Any,
    heading: Any,
    length: Any,
    nz: Any,
    kp_heading: float,
    pi: float,
    sine_out: Any,
) -> None:
    """`steering_control` between its two ``arcsin``: the heading reference, the yaw rate
    and the clipped sine of the slip angle."""
    n_scenes, n = heading.shape
    quarter = pi / 4
    two_pi = 2 * pi
    for b in range(n_scenes):
        for k in range(n):
            command = heading_command[b, k]
            command = command if command > -quarter else -quarter
            ref = 0.0 + (command if command < quarter else quarter)
            rate = kp_heading * (np.remainder(ref - heading[b, k] + pi, two_pi) - pi)
            sine = length[b, k] / 2 / nz[b, k] * rate
            sine = sine if sine > -1.0 else -1.0
            sine_out[b, k] = sine if sine < 1.0 else 1.0


def _steering_finish(  # pragma: no cover - compiled by numba, checked against numpy by the tests
    steering: Any,
    mode: Any,
    held_steering: Any,
    alive: Any,
    max_angle: float,
    control: int,
    out: Any,
) -> None:
    """`BatchSim._steering` after the lane controller's trigonometry: its clip, the held
    angle in ``control`` mode, 0 for a wreck."""
    n_scenes, n = steering.shape
    for b in range(n_scenes):
        for k in range(n):
            steer = steering[b, k]
            steer = steer if steer > -max_angle else -max_angle
            steer = steer if steer < max_angle else max_angle
            if mode[b, k] == control:
                steer = held_steering[b, k]
            out[b, k] = steer if alive[b, k] else 0.0


class Kernels:
    """The compiled kernels (`load` builds them)."""

    def __init__(self, jit: Callable[[Callable[..., None]], Callable[..., None]]) -> None:
        self.collide = jit(_collide)
        self.neighbours = jit(_neighbours)
        self.idm_bases = jit(_idm_bases)
        self.idm_finish = jit(_idm_finish)
        self.decide = jit(_decide)
        self.step_clip = jit(_step_clip)
        self.step_move = jit(_step_move)
        self.lateral_command = jit(_lateral_command)
        self.heading_command = jit(_heading_command)
        self.steering_finish = jit(_steering_finish)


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
                kernels = Kernels(numba.njit(cache=True, nogil=True))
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
    """Compile every kernel now, for the argument types `BatchSim` passes (two vehicles,
    two lanes), so that a failure shows at load rather than in a frame."""
    f = np.zeros((1, 2))
    one = np.ones((1, 2))
    x = np.array([[0.0, 1.0]])
    i = np.zeros((1, 2), np.int64)
    t = np.ones((1, 2), bool)
    lanes = np.array([0.0, 4.0])
    front = np.full((1, 2, 2), -1, np.int64)
    rear = np.full((1, 2, 2), -1, np.int64)
    pairs = (np.array([0]), np.array([1]))
    kernels.collide(
        x, f, one, f.copy(), f, 5 * one, 2 * one, 5.4 * one, *pairs, 0.1,
        ~t, f.copy(), f.copy(), ~t,
    )  # fmt: skip
    kernels.neighbours(x, f, lanes, 3.0, -5.0, 100.0, front, rear)
    cols = np.zeros((1, 2, 8))
    rows = np.zeros((1, 2, 8), np.int64)
    kernels.idm_bases(
        x, one, one, f, t, one, one, front, rear, i, 3 * one, -5 * one, 5 * one, 1.5 * one,
        30.0, rows, rows.copy(), cols, cols.copy(),
    )  # fmt: skip
    kernels.idm_finish(cols, cols.copy(), rows, rows.copy(), 3 * one, cols.copy())
    kernels.decide(
        cols, x, f, one, one, f, i, i.copy(), f.copy(), t, t, i.copy(), one, f, t, 6 * one,
        3 * one, -5 * one, 5 * one, 1.5 * one, f, 0.2 * one, 2 * one, lanes, 4.0, 105.0, 1.0,
        1.0, 1 / 0.6, 0.1, i.copy(), f.copy(),
    )  # fmt: skip
    kernels.step_clip(one, f, f, ~t, 0.1, 40.0, -40.0, 10.0, f.copy(), f.copy())
    kernels.step_move(
        x, f, f, one, f, one, f, f, 5 * one, 0.1, ~t, f, f, ~t, lanes, 100.0, np.pi,
        f.copy(), f.copy(), f.copy(), f.copy(), ~t, i.copy(),
    )  # fmt: skip
    kernels.lateral_command(f, f, one, 1 / 0.6, NOT_ZERO, f.copy(), f.copy())
    kernels.heading_command(f, f, 5 * one, one, 5.0, np.pi, f.copy())
    kernels.steering_finish(f, i, f, t, np.pi / 3, 3, f.copy())


def backend_name() -> str:
    """``"numba X.Y.Z"`` or ``"numpy"``: the path `BatchSim` takes in this process."""
    if load() is None:
        return "numpy"
    import numba

    return f"numba {numba.__version__}"
