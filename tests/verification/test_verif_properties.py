"""Invariants that hold by construction, checked on drawn scenes and over env steps.

1. The shield never returns an action its own check rejects: a vetoed action becomes
   SLOWER (always allowed) or IDLE, and IDLE is chosen only when the lane-keeping margin,
   the one thing IDLE is checked against, is non-negative.
2. ``mask`` and ``check`` agree action by action (both read one scan), and so does
   ``decide``.
3. In the env with the shield on, the ego's lane controller only gets a new target lane
   from an executed lane change, and that lane change is allowed by ``mask`` in the state
   it was decided in: the env executes ``check``'s action, which (1, 2) the mask allows.

Claims such as "the shielded ego is never at fault" are not provable; campaigns test them.
"""

import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from marl_ribppo import Action, TrafficState
from marl_ribppo.egos import greedy_action
from marl_ribppo.env.parallel import SHIELD_REASONS, HighwayParallelEnv
from marl_ribppo.hdv import make_policy
from marl_ribppo.shield import SafetyShield, ShieldParams
from verification.evaluate import build_scenario, ego_target_lane
from verification.families import FAMILIES
from verification.strategies import family_points, traffic_states

SHIELDS = [
    SafetyShield(ShieldParams()),
    SafetyShield(ShieldParams(prediction="constant_acceleration")),
    SafetyShield(ShieldParams(lane_keeping="rss", r_safe=1.0)),
]
ACTIONS = list(Action)


def target_lanes(state):
    lane = int(state.lane[0])
    return [None] + [t for t in (lane - 1, lane, lane + 1) if 0 <= t < state.lane_count]


# Hard cases: the left road edge, a front vehicle exactly at the safe distance (5 m + 1 s *
# 20 m/s = 25 m bumper gap), two vehicles level with the ego on both sides, and a lane change
# under way with a vehicle ahead in the target lane.
EDGE = TrafficState(x=[100.0, 140.0], y=[0.0, 0.0], vx=[25.0, 20.0])
AT_SAFE_DISTANCE = TrafficState(x=[100.0, 130.0], y=[4.0, 4.0], vx=[20.0, 20.0])
LEVEL = TrafficState(x=[100.0, 100.0, 100.0], y=[4.0, 0.0, 8.0], vx=[25.0, 25.0, 25.0])
UNDER_WAY = TrafficState(x=[100.0, 112.0], y=[5.5, 8.0], vx=[25.0, 18.0], vy=[1.5, 0.0])


@given(traffic_states(), st.sampled_from(range(len(SHIELDS))), st.data())
@example(EDGE, 0, None)
@example(AT_SAFE_DISTANCE, 0, None)
@example(LEVEL, 1, None)
@example(UNDER_WAY, 2, None)
def test_the_shield_never_returns_an_action_its_check_rejects(state, which, data):
    shield = SHIELDS[which]
    lanes = target_lanes(state)
    chosen = lanes if data is None else [data.draw(st.sampled_from(lanes))]
    for target in chosen:
        for action in ACTIONS:
            decision = shield.check(state, action, target_lane=target)
            again = shield.check(state, decision.action, target_lane=target)
            assert again.allowed, (action, decision, again)
            assert decision.allowed == (decision.action == action)


@given(traffic_states(), st.sampled_from(range(len(SHIELDS))))
@example(EDGE, 0)
@example(AT_SAFE_DISTANCE, 0)
@example(LEVEL, 1)
@example(UNDER_WAY, 2)
def test_mask_check_and_decide_agree(state, which):
    shield = SHIELDS[which]
    for target in target_lanes(state):
        mask = shield.mask(state, target_lane=target)
        decided = shield.decide(state, target_lane=target)
        for action in ACTIONS:
            decision = shield.check(state, action, target_lane=target)
            assert bool(mask[action]) == decision.allowed, (action, target)
            assert decided[action] == decision


def lane_changes_are_allowed(env, shield, action):
    """Step the env with ``action``; check invariant 3; return whether the ego is alive."""
    state = env.traffic_state()
    target = ego_target_lane(env)
    mask = shield.mask(state, target_lane=target)
    decision = shield.check(state, action, target_lane=target)
    assert mask[decision.action]
    _, _, _, _, infos = env.step({"ego_0": int(action)})
    if "ego_0" in infos:
        assert SHIELD_REASONS[infos["ego_0"]["shield_reason"]] == decision.reason
    new_target = ego_target_lane(env)
    if new_target != target:
        assert decision.action.is_lane_change and mask[decision.action]
        assert new_target == target + decision.action.lane_delta
    return "ego_0" in env.agents


@settings(max_examples=6, deadline=None)
@given(
    st.sampled_from(sorted(FAMILIES)).flatmap(lambda f: st.tuples(st.just(f), family_points(f))),
    st.integers(0, 3),
)
def test_the_greedy_ego_never_starts_a_lane_change_the_mask_forbids(case, seed):
    family, point = case
    config = build_scenario(family, point, shield="on")
    env = HighwayParallelEnv(config)
    env.reset(seed=seed)
    shield = SafetyShield(config.shield_params)
    while True:
        state = env.traffic_state()
        action = greedy_action(state, ego_target_lane(env))
        if not lane_changes_are_allowed(env, shield, action):
            break


MANOEUVRES = {
    "idm": st.just({}),
    "cut_in": st.fixed_dictionaries(
        {
            "gap": st.floats(2.0, 30.0),
            "speed_diff": st.floats(-8.0, 4.0),
            "trigger_time": st.just(0.0),
        }
    ),
    "brake_check": st.fixed_dictionaries(
        {
            "deceleration": st.floats(0.0, 8.0),
            "duration": st.floats(0.0, 3.0),
            "trigger_time": st.just(0.0),
        }
    ),
    "squeeze": st.fixed_dictionaries(
        {"offset": st.floats(-10.0, 20.0), "trigger_time": st.just(0.0)}
    ),
    "tailgate": st.fixed_dictionaries({"distance": st.floats(0.5, 20.0)}),
}


class ShieldedDriving(RuleBasedStateMachine):
    """The env with the shield on, stepped by greedy or random ego actions while the HDVs
    switch manoeuvres; invariant 3 and the trace's bookkeeping are checked every step."""

    @initialize(
        case=st.sampled_from(sorted(FAMILIES)).flatmap(
            lambda f: st.tuples(st.just(f), family_points(f))
        ),
        seed=st.integers(0, 5),
    )
    def start(self, case, seed):
        family, point = case
        config = build_scenario(family, point, shield="on")
        self.env = HighwayParallelEnv(config)
        self.env.reset(seed=seed)
        self.shield = SafetyShield(config.shield_params)
        self.alive = True
        self.steps = 0

    def step(self, action):
        self.alive = lane_changes_are_allowed(self.env, self.shield, action)
        self.steps += 1

    @precondition(lambda self: getattr(self, "alive", False))
    @rule()
    def greedy(self):
        state = self.env.traffic_state()
        self.step(greedy_action(state, ego_target_lane(self.env)))

    @precondition(lambda self: getattr(self, "alive", False))
    @rule(action=st.sampled_from(ACTIONS))
    def random_action(self, action):
        self.step(action)

    @precondition(lambda self: getattr(self, "alive", False) and bool(self.env._policies))
    @rule(data=st.data())
    def switch_manoeuvre(self, data):  # (a free scene may have no HDV to switch)
        rows = sorted(self.env._policies)  # the scripted HDVs
        row = data.draw(st.sampled_from(rows))
        name = data.draw(st.sampled_from(sorted(MANOEUVRES)))
        params = dict(data.draw(MANOEUVRES[name]))
        if "trigger_time" in params:
            params["trigger_time"] = self.env.traffic_state().time  # act from now on
        policy = make_policy(name, params)
        policy.reset(self.env.traffic_state(), row, self.env._context)
        self.env._policies[row] = policy

    @precondition(lambda self: hasattr(self, "env") and not self.alive)
    @rule(seed=st.integers(0, 5))
    def restart(self, seed):  # after a crash (or the end of the episode), a new episode
        self.env.reset(seed=seed)
        self.alive = True

    @invariant()
    def the_scene_is_finite(self):
        if hasattr(self, "env"):
            assert np.all(np.isfinite(self.env.traffic_state().as_array()))


ShieldedDriving.TestCase.settings = settings(max_examples=8, stateful_step_count=15, deadline=None)
test_shielded_driving = ShieldedDriving.TestCase
