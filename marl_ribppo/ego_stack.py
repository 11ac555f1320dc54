"""The ego's stack: from a meta-action to the acceleration and target lane it drives with.

One step of the stack (docs/shield.md, section 7, and docs/environment.md):

1. the safety shield checks the proposed meta-action (`marl_ribppo.shield`) and may replace
   it (a vetoed lane change keeps the lane; a vetoed FASTER or IDLE becomes SLOWER);
2. the executed meta-action moves the target speed (FASTER / SLOWER, by ``ego.speed_step``
   from the target or from the ego's speed) or the target lane;
3. the safety model (`marl_ribppo.safety.invariant_guard`, when the shield's lane keeping is
   the invariant rule and the MPC's gap constraint is on) bounds the acceleration by the
   judge's RSS distance to every vehicle ahead in the guarded lanes, and commands the
   fail-safe brake when `SafetyModel.needs_fail_safe` says so;
4. the MPC's emergency brake holds the ego at ``a_min`` for a wreck inside its stopping
   distance;
5. otherwise the longitudinal MPC plans the acceleration towards the target speed behind
   the binding vehicle, capped by the safety model's bound.

`EgoStack.begin` does 1-4 and returns the command, or None with the MPC's request pending;
`EgoStack.finish` completes it from the MPC's result. `solve_pending` is the batch
interface: the pending solves of many stacks in one call (`marl_ribppo.mpc.solve_many`), as
a batched vector env steps its scenes. The stack reads a `TrafficState` and the two numbers the lane
controller keeps (its target lane, the speed the MPC is fed); it never touches a simulator.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from marl_ribppo.actions import Action
from marl_ribppo.env.stats import EpisodeStats
from marl_ribppo.footprint import NO_VEHICLE, front_in_corridors, guarded_lanes, occupants
from marl_ribppo.hdv import Accelerate
from marl_ribppo.mpc import LongitudinalMPC, MPCRequest, MPCResult, solve_many
from marl_ribppo.mpc.params import MPCParams, effective_front_speed
from marl_ribppo.safety import invariant_guard
from marl_ribppo.scenario import ScenarioConfig
from marl_ribppo.shield import SafetyShield, ShieldReason
from marl_ribppo.state import TrafficState


class EgoStack:
    """The ego's shield, target speed and lane, safety model, emergency brake and MPC, with
    the state they keep over an episode (`reset` starts one)."""

    def __init__(self, config: ScenarioConfig) -> None:
        self.config = config
        self.mpc = LongitudinalMPC(config.mpc, front_gap_constraint=config.ego.front_gap_constraint)
        self.shield: SafetyShield | None = None
        if config.shield.mode != "off":
            self.shield = SafetyShield(config.shield_params)
        self.safety = config.shield_params.model
        self.reset(0.0)

    def reset(self, desired_speed: float) -> None:
        """Start an episode with the target speed at ``desired_speed`` [m/s]."""
        self.desired_speed = desired_speed
        self.target_speed = desired_speed
        self.prev_accel = 0.0
        self.emergency_row = NO_VEHICLE  # the wreck an emergency brake holds for
        self.unsafe_steps = 0  # consecutive steps begun inside the judge's RSS distance
        self.accel_cap = math.inf  # the safety model's bound on this step's acceleration
        self.mpc_fallback = False
        self.mpc.reset()  # cold start: an episode's solves never depend on the previous one
        self.request: tuple[MPCRequest, int] | None = None
        self.clear_step()

    def clear_step(self) -> None:
        """Forget the previous step's decision (what the infos report of it)."""
        self.shield_reason = ShieldReason.OK
        self.executed: Action | None = None
        self.lane_change_started = False
        self.shield_miss = False  # this step: even the fail-safe fell short from a safe state
        self.rss_margin = math.inf  # this step began this far outside the judge's distance

    @property
    def guards_invariant(self) -> bool:
        """Whether the controller enforces the safety model (`marl_ribppo.safety`): the
        MPC's gap constraint is on and the shield's lane keeping is the invariant rule."""
        return bool(
            self.config.ego.front_gap_constraint
            and self.shield is not None
            and self.shield.params.lane_keeping == "invariant"
        )

    def begin(
        self,
        state: TrafficState,
        meta: Action,
        target_lane: int,
        speed: float,
        stats: EpisodeStats,
    ) -> Accelerate | None:
        """Steps 1-4 of the module docstring for the proposed ``meta``, with the lane
        controller's ``target_lane`` and the ``speed`` [m/s] the MPC is fed; the command,
        or None when the MPC's solve is pending (`request`, `finish`). Counts the shield's
        vetoes, fail-safe and emergency brakes and shield misses in ``stats``."""
        if self.shield is not None:
            decision = self.shield.check(state, meta, target_lane=target_lane)
            self.shield_reason = decision.reason
            if not decision.allowed:
                stats.shield[decision.reason.value] += 1
            meta = decision.action
        cfg = self.config.ego
        self.executed = meta
        if cfg.speed_step_from == "speed" and meta in (Action.FASTER, Action.SLOWER):
            # as highway-env's MDPVehicle: a step from the speed the MPC is fed
            step = cfg.speed_step if meta is Action.FASTER else -cfg.speed_step
            self.target_speed = min(max(speed + step, 0.0), cfg.max_speed)
        elif meta is Action.FASTER:
            self.target_speed = min(self.target_speed + cfg.speed_step, cfg.max_speed)
        elif meta is Action.SLOWER:
            self.target_speed = max(self.target_speed - cfg.speed_step, 0.0)
        elif meta.is_lane_change:
            wanted = min(max(target_lane + meta.lane_delta, 0), self.config.lane_count - 1)
            self.lane_change_started = wanted != target_lane
            target_lane = wanted
        front, gap = front_row(state, target_lane)
        self.accel_cap = math.inf
        if self.guards_invariant:
            lanes = guarded_lanes(state, target_lane)
            period = 1.0 / self.config.policy_frequency
            guard = invariant_guard(state, lanes, self.safety, period, speed)
            self.rss_margin = guard.margin
            self.unsafe_steps = self.unsafe_steps + 1 if guard.unsafe else 0
            if guard.binding != NO_VEHICLE:
                self.accel_cap = guard.cap
                if self.safety.needs_fail_safe(guard, self.unsafe_steps, period):
                    # The fail-safe manoeuvre: the proper response is owed, or nothing
                    # milder keeps the next step safe (`SafetyModel.needs_fail_safe`).
                    # From a safe state even the fail-safe falling short is a shield miss.
                    if not guard.unsafe and guard.fail_safe_margin < 0.0:
                        stats.shield_misses += 1
                        self.shield_miss = True
                    return self._brake(self.safety.fail_safe(), target_lane, stats)
                front, gap = guard.binding, guard.gap  # the MPC's gap constraint: the binding one
        gap, front_speed = front_prediction(state, front, gap, self.config.mpc)
        if self._emergency(state, front, gap, target_lane):
            return self._brake(self.config.mpc.a_min, target_lane, stats)
        request = self.mpc.prepare(
            speed=speed,
            prev_acceleration=self.prev_accel,
            target_speed=self.target_speed,
            front_gap=gap,
            front_speed=front_speed,
        )
        self.request = (request, target_lane)
        return None

    def _brake(self, accel: float, target_lane: int, stats: EpisodeStats) -> Accelerate:
        self.prev_accel = accel
        self.mpc_fallback = False
        stats.emergency_brakes += 1
        return Accelerate(accel, target_lane)

    @property
    def mpc_request(self) -> MPCRequest | None:
        """The MPC solve `begin` left pending, None if none."""
        return None if self.request is None else self.request[0]

    def finish(self, result: MPCResult | None, stats: EpisodeStats) -> Accelerate:
        """The command of the pending step from its MPC ``result`` (solved here when None):
        the planned acceleration, capped by the safety model's bound."""
        if self.request is None:
            raise RuntimeError("EgoStack.finish without a pending MPC request")
        request, target_lane = self.request
        if result is None:
            result = solve_many([self.mpc], [request])[0]
        accel = result.acceleration
        if accel > self.accel_cap:  # the safety model's bound (`invariant_guard`)
            accel = self.accel_cap
        self.prev_accel = accel
        self.mpc_fallback = result.used_fallback
        stats.mpc_fallbacks += int(result.used_fallback)
        self.request = None
        return Accelerate(accel, target_lane)

    def _emergency(self, state: TrafficState, front: int, gap: float, target_lane: int) -> bool:
        """Whether the MPC's emergency brake applies (`MPCParams.emergency_brake`).

        It begins when the front vehicle of the gap constraint (row ``front``, ``gap``
        ahead) is a wreck inside the stopping distance ``gap_min + v^2 / (2 |a_min|)``. Once
        begun it holds, whatever the front vehicle is, while that wreck is still ahead of
        the ego's centre in a lane the ego guards and the ego still moves; the episode's
        reset ends it.
        """
        mpc = self.config.mpc
        if not (mpc.emergency_brake and self.config.ego.front_gap_constraint):
            return False
        speed = float(state.vx[0])
        if front != NO_VEHICLE and bool(state.crashed[front]):
            if gap < mpc.gap_min + speed * speed / (2.0 * abs(mpc.a_min)):
                self.emergency_row = front
                return True
        held = self.emergency_row
        if held == NO_VEHICLE:
            return False
        in_path = bool(occupants(state, guarded_lanes(state, target_lane))[held])
        if speed > 0.0 and in_path and float(state.x[held]) >= float(state.x[0]):
            return True
        self.emergency_row = NO_VEHICLE
        return False


def solve_pending(stacks: Sequence[EgoStack]) -> list[MPCResult | None]:
    """The batch interface: the MPC solves `EgoStack.begin` left pending in ``stacks``, in
    one call (`marl_ribppo.mpc.solve_many`); None for a stack with nothing pending. Each
    result goes to its stack's `EgoStack.finish`."""
    pending = [(k, stack.request[0]) for k, stack in enumerate(stacks) if stack.request]
    out: list[MPCResult | None] = [None] * len(stacks)
    if pending:
        results = solve_many([stacks[k].mpc for k, _ in pending], [r for _, r in pending])
        for (k, _), result in zip(pending, results, strict=True):
            out[k] = result
    return out


def front_row(state: TrafficState, target_lane: int) -> tuple[int, float]:
    """The row of the MPC's front vehicle (`NO_VEHICLE` if none) and the gap to it: the
    nearest ahead in the lanes the ego guards (`marl_ribppo.footprint.guarded_lanes`)."""
    return front_in_corridors(state, guarded_lanes(state, target_lane), 0)


def front_prediction(
    state: TrafficState, front: int, gap: float, mpc: MPCParams | None
) -> tuple[float, float]:
    """The gap [m] and the speed [m/s] the gap constraint predicts for the front vehicle
    in row ``front`` at ``gap`` (inf, 0 without one).

    With ``mpc.front_prediction = "braking"`` a braking front vehicle is predicted at
    `effective_front_speed`, and a wreck (``crashed``) at 0: it stops where it is, however
    fast it is still sliding, since the deceleration a crash gives it is not yet in ``ax``
    the step it happens.
    """
    if front == NO_VEHICLE:
        return math.inf, 0.0
    speed = float(state.vx[front])
    if mpc is None or mpc.front_prediction != "braking":
        return gap, speed
    if state.crashed[front]:
        return gap, 0.0
    return gap, effective_front_speed(speed, float(state.ax[front]), mpc.horizon * mpc.dt)


def ego_front(
    state: TrafficState, target_lane: int, mpc: MPCParams | None = None
) -> tuple[float, float]:
    """The MPC's front vehicle: the nearest ahead whose body occupies a lane the ego guards
    (its own, any its body reaches into, its target lane): (gap between the bodies [m], the
    speed the gap constraint predicts it at, `front_prediction`)."""
    front, gap = front_row(state, target_lane)
    return front_prediction(state, front, gap, mpc)


__all__ = ["EgoStack", "ego_front", "front_prediction", "front_row", "solve_pending"]
