"""evaluate_point runs one episode in the real env, deterministically; the egos under test."""

import subprocess
import sys

import numpy as np
import pytest

from marl_ribppo import Action, TrafficState
from marl_ribppo.cli import main as marl_main
from marl_ribppo.config import ConfigError
from marl_ribppo.egos import GreedyParams, greedy_action, lane_value, make_ego
from marl_ribppo.shield import SafetyShield
from verification.evaluate import build_scenario, evaluate_point, make_request, trace_of
from verification.families import get_family

POINT = {"gap": 10.0, "speed_diff": -4.0, "trigger_time": 2.0}


def test_same_inputs_same_evaluation():
    first = evaluate_point("cut_in", POINT, seed=3, shield="off")
    second = evaluate_point("cut_in", POINT, seed=3, shield="off")
    assert first == second and len(first.trace_hash) == 64
    # this cut-in ends the weakened stack's episode early
    assert first.ego_crashed and first.steps < 20
    benign = evaluate_point("cut_in", get_family("cut_in").benign_point(), seed=3)
    assert benign.steps == 20 and not benign.ego_crashed  # 10 s at 2 Hz
    assert evaluate_point("cut_in", POINT, seed=4, shield="off").trace_hash != first.trace_hash
    other = evaluate_point("cut_in", {**POINT, "gap": 12.0}, seed=3, shield="off")
    assert other.trace_hash != first.trace_hash


def test_a_fresh_process_reproduces_the_hash():
    code = (
        "from verification.evaluate import evaluate_point;"
        f"print(evaluate_point('cut_in', {POINT!r}, seed=3).trace_hash)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == evaluate_point("cut_in", POINT, seed=3).trace_hash


def test_the_trace_records_the_shields_decisions():
    request = make_request("brake_check", get_family("brake_check").benign_point(), seed=0)
    trace, _ = trace_of(request)
    config = build_scenario("brake_check", get_family("brake_check").benign_point())
    shield = SafetyShield(config.shield_params)
    assert trace.interventions() > 0  # the greedy ego's FASTER meets the lane-keeping check
    for k in range(trace.steps):
        decision = shield.check(
            trace.states[k], trace.proposed[k], target_lane=trace.target_lane[k]
        )
        assert decision.action == trace.executed[k]
        assert decision.reason.value == trace.shield_reason[k]
    assert trace.adversaries == (1,)
    off = trace_of(
        make_request("brake_check", get_family("brake_check").benign_point(), shield="off")
    )[0]
    assert off.interventions() == 0 and off.proposed == off.executed


def test_spec_and_shield_errors_are_clear():
    with pytest.raises(ConfigError, match="did you mean 'not_at_fault'"):
        evaluate_point("cut_in", POINT, spec="not_at_faul")
    with pytest.raises(ConfigError, match="'on' or 'off'"):
        evaluate_point("cut_in", POINT, shield="maybe")
    with pytest.raises(ConfigError, match="nor a run directory"):
        make_ego("/nonexistent/run")


def scene(front_by_lane, lane=1, speed=24.0):
    """The ego in ``lane``; ``front_by_lane`` maps a lane to (gap ahead [m], speed)."""
    x, y, vx = [100.0], [lane * 4.0], [speed]
    for other, (gap, v) in front_by_lane.items():
        x.append(100.0 + gap + 5.0)
        y.append(other * 4.0)
        vx.append(v)
    return TrafficState(x=x, y=y, vx=vx)


def test_greedy_asks_for_the_lane_whose_front_vehicle_is_farther_or_faster():
    boxed = scene({0: (20.0, 22.0), 1: (30.0, 20.0), 2: (80.0, 25.0)})
    assert greedy_action(boxed, target_lane=1) is Action.LANE_RIGHT
    assert greedy_action(boxed, target_lane=2) is Action.FASTER  # a lane change under way
    clear = scene({0: (20.0, 22.0), 2: (25.0, 24.0)})
    assert greedy_action(clear, target_lane=1) is Action.FASTER  # its own lane is best
    left = scene({0: (100.0, 30.0), 1: (15.0, 20.0), 2: (10.0, 20.0)}, lane=1)
    assert greedy_action(left) is Action.LANE_LEFT
    p = GreedyParams()
    assert lane_value(clear, 1, p) == p.horizon + p.speed_weight * (40.0 - 24.0)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    run = tmp_path_factory.mktemp("run") / "ribppo"
    flags = ["--total-steps", "24", "--num-steps", "12", "--num-envs", "1", "--max-cycles", "10"]
    code = marl_main(
        [
            "train",
            "--algo",
            "ribppo-s",
            "--scenario",
            "normal",
            "--out",
            str(run),
            *flags,
            "--update-epochs",
            "1",
        ]
    )
    assert code == 0
    return run


def test_a_trained_run_drives_the_ego_with_its_own_observation(tiny_run):
    ego = make_ego(str(tiny_run))
    on = ego.overrides("on")
    assert on["shield"]["mode"] == "mask" and on["ego"]["front_gap_constraint"]
    assert on["ego"]["observation"] == "risk_image"
    off = ego.overrides("off")
    assert off["shield"]["mode"] == "off" and not off["ego"]["front_gap_constraint"]
    first = evaluate_point("cut_in", POINT, seed=1, ego=str(tiny_run), shield="on")
    again = evaluate_point("cut_in", POINT, seed=1, ego=str(tiny_run), shield="on")
    assert first.trace_hash == again.trace_hash and first.steps > 0


def test_a_batch_of_evaluations_with_a_trained_ego_is_each_evaluation_alone(tiny_run):
    """On the numpy simulator `run_requests` steps the episodes together and asks the trained
    policy for all of them in one forward pass; every evaluation stays `run_request`'s."""
    from verification.evaluate import make_request, run_request, run_requests
    from verification.families import get_family

    fam = get_family("cut_in")
    rng = np.random.default_rng(5)
    requests = [
        make_request(
            "cut_in",
            fam.from_unit(rng.random(fam.ndim)),
            seed=k,
            ego=str(tiny_run),
            simulator="numpy",
        )
        for k in range(6)
    ]
    alone = [run_request(r) for r in requests]
    together = run_requests(requests)
    assert [e.trace_hash for e in together] == [e.trace_hash for e in alone]
    assert [e.robustness for e in together] == [e.robustness for e in alone]
    policy = make_ego(str(tiny_run)).policy
    obs = [rng.random(policy.obs_shape).astype(np.float32) for _ in range(5)]
    infos = [{"action_mask": np.array([1, 1, k % 2, 1, 1], bool)} for k in range(5)]
    assert policy.act_batch(obs, infos) == [
        policy.act(o, i) for o, i in zip(obs, infos, strict=True)
    ]


def test_reused_envs_give_the_episodes_of_new_ones():
    """`run_episodes` takes its batches' envs from an `EnvPool` and gives them back: a
    second round, its requests in another order (so each env last drove another family's
    or seed's episode), builds no env and gives the traces that new envs give."""
    from marl_ribppo.scenario import load_scenario
    from verification.evaluate import EnvPool, request_ego, run_episodes

    rng = np.random.default_rng(11)
    requests = []
    for k, name in enumerate(("cut_in", "brake_check", "tailgate", "free", "cut_in", "free")):
        fam = get_family(name)
        point = fam.from_unit(rng.random(fam.ndim))
        requests.append(make_request(name, point, seed=k, simulator="numpy"))

    def items(order):
        configs = [load_scenario(requests[i].scenario) for i in order]
        return [
            (c, requests[i].seed, request_ego(requests[i], c), requests[i].adversaries)
            for i, c in zip(order, configs, strict=True)
        ]

    order = list(range(len(requests)))
    fresh = [t.hash() for t in run_episodes(items(order), pool=None)]
    pool = EnvPool()
    first = [t.hash() for t in run_episodes(items(order), pool=pool)]
    built = {id(env) for envs in pool._idle.values() for env in envs}
    again = run_episodes(items(order[::-1]), pool=pool)
    # one env per scene of a batch; a later batch of the same road reuses them already
    assert 1 <= len(built) <= len(requests)
    assert {id(env) for envs in pool._idle.values() for env in envs} == built
    assert first == fresh and [t.hash() for t in again] == fresh[::-1]
    pool.clear()
    assert not pool._idle
