"""The MPC's braking-aware front prediction (MPCParams.front_prediction = "braking")."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from marl_ribppo.config import deep_merge
from marl_ribppo.egos import make_ego
from marl_ribppo.mpc.params import MPCParams, effective_front_speed
from marl_ribppo.scenario import load_scenario
from verification.evaluate import run_episode
from verification.specs import check_spec


@pytest.mark.parametrize(
    ("speed", "accel", "horizon", "expected"),
    [
        (20.0, 1.0, 5.0, 20.0),  # not braking: its own speed
        (20.0, 0.0, 5.0, 20.0),
        (30.0, -2.0, 5.0, (150.0 - 25.0) / 5.0),  # still moving at T: (v T + a T^2 / 2) / T
        (20.0, -4.0, 5.0, (100.0 - 50.0) / 5.0),  # stops exactly at T
        (20.0, -8.0, 5.0, (400.0 / 16.0) / 5.0),  # stops at 2.5 s: stopping distance / T
        (0.0, -8.0, 5.0, 0.0),
    ],
)
def test_effective_front_speed_by_hand(speed, accel, horizon, expected):
    assert effective_front_speed(speed, accel, horizon) == pytest.approx(expected)


@given(
    st.floats(0.0, 40.0),
    st.floats(-10.0, 3.0),
    st.integers(1, 30),
    st.floats(0.05, 1.0),
)
def test_the_prediction_never_runs_ahead_of_the_braking_vehicle(speed, accel, steps, dt):
    # At every step of the horizon the constant effective speed predicts at most the
    # distance the vehicle covers braking at `accel` to a standstill (the chord of a concave
    # travel curve), and never less than 0.
    horizon = steps * dt
    v_eff = effective_front_speed(speed, accel, horizon)
    t = np.linspace(0.0, horizon, 4 * steps + 1)
    a = min(accel, 0.0)
    if a < 0.0:
        moving = np.minimum(t, speed / -a)
        travel = speed * moving + 0.5 * a * moving**2
    else:
        travel = speed * t
    assert v_eff >= 0.0
    assert np.all(v_eff * t <= travel + 1e-9)


def test_front_prediction_is_checked():
    with pytest.raises(ValueError, match="front_prediction"):
        MPCParams(front_prediction="psychic")


def _episode(mode):
    # The ego at 30 m/s, 45 m behind (bumper to bumper) a vehicle that brakes at 7 m/s^2
    # to a standstill after 1 s; the left lane is occupied at its side all along.
    scene = {
        "name": "brake_ahead",
        "lane_count": 2,
        "duration": 12.0,
        "ego": {"lane": 1, "x": 100.0, "speed": 30.0, "desired_speed": 30.0},
        "hdv": [
            {
                "lane": 1,
                "x": 50.0,
                "speed": 30.0,
                "policy": "replay",
                "params": {"commands": [[0.0, 0.0]] * 2 + [[-7.0, 0.0]] * 22, "then": "hold"},
            },
            {"lane": 0, "x": 0.0, "speed": 30.0, "idm": {"enable_lane_change": False}},
        ],
        "mpc": {"front_prediction": mode},
    }
    ego = make_ego("greedy")
    # The headway rule: with the invariant rule the safety model's guard brakes for the
    # vehicle whatever the MPC predicts, and the prediction no longer decides the outcome.
    stack = deep_merge(ego.overrides("on"), {"shield": {"params": {"lane_keeping": "headway"}}})
    config = load_scenario(deep_merge(load_scenario(scene).to_dict(), stack))
    trace, _ = run_episode(config, 0, ego, adversaries=(0,))
    return check_spec(trace, "not_at_fault")


def test_the_braking_prediction_stops_behind_a_brake_check_the_constant_one_hits():
    constant, braking = _episode("constant_speed"), _episode("braking")
    assert constant.detail["rule"] == "rear_end" and constant.robustness < 0.0
    assert braking.detail["rule"] == "no_collision" and braking.robustness > 0.0


def test_the_gap_constraint_predicts_a_wreck_stopped_and_a_braking_car_by_its_chord():
    from marl_ribppo.ego_stack import ego_front
    from marl_ribppo.state import TrafficState

    mpc = MPCParams()  # the default: braking, horizon 10 x 0.5 s = 5 s
    constant = MPCParams(front_prediction="constant_speed")
    front = ego_front  # the stack's own prediction
    assert mpc.front_prediction == "braking"

    def scene(crashed, ax):
        return TrafficState(
            x=[0.0, 40.0], y=[4.0, 4.0], vx=[25.0, 20.0], ax=[0.0, ax], crashed=[False, crashed]
        )

    # A wreck still sliding at 20 m/s (its crash deceleration not yet in ax): a standstill.
    assert front(scene(True, 0.0), 1, mpc) == pytest.approx((35.0, 0.0))
    assert front(scene(True, 0.0), 1, constant) == pytest.approx((35.0, 20.0))
    assert front(scene(True, 0.0), 1) == pytest.approx((35.0, 20.0))
    # Braking at 4 m/s^2 it stops at exactly T = 5 s, 50 m on: 10 m/s over the horizon.
    assert front(scene(False, -4.0), 1, mpc) == pytest.approx((35.0, 10.0))
    assert front(scene(False, -4.0), 1, constant) == pytest.approx((35.0, 20.0))


def test_the_emergency_brake_meets_a_wreck_inside_the_stopping_distance_at_once():
    import marl_ribppo
    from marl_ribppo.actions import Action
    from marl_ribppo.hdv import Accelerate
    from marl_ribppo.state import TrafficState

    def command(gap: float, crashed: bool, **mpc):
        env = marl_ribppo.parallel_env("normal", mpc=mpc, seed=0)
        env.reset(seed=0)
        env.ego_stack.prev_accel = 0.0
        state = TrafficState(
            x=[0.0, 5.0 + gap], y=[4.0, 4.0], vx=[25.0, 5.0], crashed=[False, crashed]
        )
        return env._ego_command(state, int(Action.IDLE)), env

    # 25 m/s stops in 5 + 25^2 / 12 = 57.1 m at a_min = -6 m/s^2
    cmd, env = command(40.0, True, emergency_brake=True)
    assert isinstance(cmd, Accelerate) and cmd.acceleration == -6.0
    assert env.episode_summary()["emergency_brakes"] == 1
    # outside the stopping distance, a moving front vehicle, or the option off: the MPC plans
    # (its first step is jerk-bounded: at most 8 m/s^3 x 0.5 s = 4 m/s^2 below 0)
    for gap, crashed, on in ((70.0, True, True), (40.0, False, True), (40.0, True, False)):
        cmd, env = command(gap, crashed, emergency_brake=on)
        assert cmd is None and env.mpc_request is not None
        assert env.episode_summary()["emergency_brakes"] == 0
    # the front-gap constraint off (the ablations without a safety layer): no emergency
    env = marl_ribppo.parallel_env(
        "normal", mpc={"emergency_brake": True}, ego={"front_gap_constraint": False}, seed=0
    )
    env.reset(seed=0)
    state = TrafficState(x=[0.0, 45.0], y=[4.0, 4.0], vx=[25.0, 5.0], crashed=[False, True])
    assert env._ego_command(state, int(Action.IDLE)) is None


def test_the_emergency_brake_holds_once_begun_and_ends_when_the_wreck_is_out_of_the_path():
    import marl_ribppo
    from marl_ribppo.actions import Action
    from marl_ribppo.hdv import Accelerate
    from marl_ribppo.state import TrafficState

    env = marl_ribppo.parallel_env("normal", mpc={"emergency_brake": True}, seed=0)
    env.reset(seed=0)

    def command(**fields):
        # the ego in lane 1 at 20 m/s (stops in 5 + 400 / 12 = 38.3 m), the wreck 30 m
        # ahead (bumper to bumper: 25 m) in lane 1, a moving car 15 m ahead in lane 0
        scene = {
            "x": [0.0, 30.0, 15.0],
            "y": [4.0, 4.0, 0.0],
            "vx": [20.0, 0.0, 20.0],
            "crashed": [False, True, False],
        }
        scene.update(fields)
        return env._ego_command(TrafficState(**scene), int(Action.IDLE))

    assert command().acceleration == -6.0  # begins: the wreck is the front vehicle
    # The moving car cuts in between (lane 1, now the front vehicle): the brake holds.
    cmd = command(y=[4.0, 4.0, 4.0])
    assert isinstance(cmd, Accelerate) and cmd.acceleration == -6.0
    # The wreck slid out of the ego's path (into lane 0 alone): the MPC plans again.
    assert command(y=[4.0, 0.0, 4.0]) is None
    assert env.episode_summary()["emergency_brakes"] == 2
    # Ended is ended: with the car in front again, no brake without a wreck in reach.
    assert command(y=[4.0, 4.0, 4.0]) is None
    # A new episode forgets it.
    assert command().acceleration == -6.0
    env.reset(seed=0)
    assert command(y=[4.0, 4.0, 4.0]) is None
