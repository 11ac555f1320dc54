"""The ``free`` family: its encoding, its bad inputs, and the samplers on its box."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from marl_ribppo.config import ConfigError
from marl_ribppo.scenario import load_scenario
from verification.campaign import CampaignConfig, run_campaign
from verification.evaluate import make_request, on_simulator, run_request
from verification.families import (
    FAMILIES,
    FREE_ACTIONS,
    MAX_FREE_SLOTS,
    decode_free,
    encode_free,
    free_family,
    get_family,
)
from verification.replay import load_counterexample, replay_counterexample, request_of
from verification.samplers import (
    SAMPLERS,
    CEMParams,
    CEMSampler,
    HypothesisSampler,
    Outcome,
    make_sampler,
    samplers_for,
)

FREE = FAMILIES["free"]
LENGTH = 5.0  # [m] every vehicle's length


def test_the_box_has_four_coordinates_per_slot_and_one_per_slot_and_step():
    # normal: 3 lanes, 30 m/s, 10 s episodes at 2 Hz -> 20 meta-actions per slot
    assert FREE.ndim == MAX_FREE_SLOTS * 4 + MAX_FREE_SLOTS * 20
    dims = {d.name: d for d in FREE.dimensions}
    assert (dims["s0_gap"].low, dims["s0_gap"].high) == (-60.0, 80.0)
    assert (dims["s5_speed"].low, dims["s5_speed"].high) == (0.0, 30.0)
    assert dims["s0_lane"].categories == 3
    assert dims["s2_present"].categories == 2
    assert dims["s3_a19"].categories == len(FREE_ACTIONS) == 5
    assert "s0_a20" not in dims


def test_a_point_decodes_to_the_scene_it_claims():
    point = encode_free(
        {
            "slots": [
                {"lane": 1, "gap": 50.0, "speed": 0.0, "actions": ["SLOWER", "LANE_LEFT"]},
                {"lane": 2, "gap": -20.0, "speed": 25.0},
            ]
        }
    )
    scene = decode_free(point)
    assert scene.dropped == () and scene.doomed == ()
    first, second = scene.slots
    # ahead: rear bumper min_gap (2 m) + gap ahead of the ego's front bumper
    assert first.offset == pytest.approx(50.0 + 2.0 + LENGTH)
    assert (first.lane, first.speed) == (1, 0.0)
    assert first.actions[:2] == ("SLOWER", "LANE_LEFT")
    assert set(first.actions[2:]) == {"IDLE"} and len(first.actions) == 20
    # behind: front bumper min_gap + |gap| behind the ego's rear bumper
    assert second.offset == pytest.approx(-(20.0 + 2.0 + LENGTH))
    # the campaign report's one-line description of the point
    from verification.families import describe_free

    assert describe_free(point) == (
        "HDV 0: lane 1, gap +50.0 m, 0.0 m/s, 2 of 20 actions not IDLE; "
        "HDV 1: lane 2, gap -20.0 m, 25.0 m/s, 0 of 20 actions not IDLE"
    )
    assert describe_free(encode_free({"slots": []})) == "no HDV (the empty road)"
    overrides = FREE.overrides(point)
    hdvs = overrides["hdv"]
    assert len(hdvs) == 2 and overrides["duration"] == 10.0
    assert hdvs[0]["x"] == [first.offset, first.offset]
    assert hdvs[0]["policy"] == "replay" and hdvs[0]["params"]["then"] == "idm"
    assert hdvs[0]["params"]["commands"][:2] == ["SLOWER", "LANE_LEFT"]
    assert FREE.rows_at(point) == [0, 1]
    # the scene loads, with the HDVs where the point put them
    config = load_scenario("normal", **overrides)
    assert [h.lane for h in config.hdv] == [1, 2]


def test_cells_cut_each_categorical_coordinate_into_equal_parts():
    dims = {d.name: d for d in FREE.dimensions}
    action = dims["s0_a0"]
    assert [action.category(u) for u in (0.0, 0.199, 0.2, 0.5, 0.8, 0.999, 1.0)] == [
        0,
        0,
        1,
        2,
        4,
        4,
        4,
    ]
    lane = dims["s0_lane"]
    assert [lane.category(v) for v in (0.0, 0.99, 1.0, 2.5, 3.0)] == [0, 0, 1, 2, 2]
    assert action.cell_centre(0) == pytest.approx(0.1)


def test_the_benign_point_is_an_empty_road():
    assert decode_free(FREE.benign_point()).slots == ()
    assert FREE.overrides(FREE.benign_point())["hdv"] == []


def test_a_slot_overlapping_an_earlier_one_is_dropped():
    point = encode_free(
        {
            "slots": [
                {"lane": 0, "gap": 10.0, "speed": 20.0},
                {"lane": 0, "gap": 14.0, "speed": 20.0},  # centres 4 m apart: overlap
                {"lane": 0, "gap": 17.0, "speed": 20.0},  # 7 m from the first: clear
            ]
        }
    )
    scene = decode_free(point)
    assert scene.dropped == (1,)
    assert [s.slot for s in scene.slots] == [0, 2]
    assert FREE.rows_at(point) == [0, 1]


def test_a_slot_spawning_inside_the_egos_fail_safe_distance_is_dropped():
    from verification.families import describe_free

    def spawned(slot, **params):
        return decode_free(encode_free({"slots": [slot]}), params=params or None)

    # normal's ego starts at up to 24 m/s; braking at 6 m/s^2 it stops in 24^2 / 12 = 48 m,
    # so a stopped vehicle ahead in its lane needs a bumper gap of 48 m (min_gap 2 + gap 46)
    assert [s.slot for s in spawned({"lane": 1, "gap": 46.0, "speed": 0.0}).slots] == [0]
    near = spawned({"lane": 1, "gap": 45.5, "speed": 0.0})
    assert near.slots == () and near.doomed == (0,)
    # a front vehicle at 16 m/s braking at 8 m/s^2 stops in 16 m: 48 - 16 = 32 m needed
    assert spawned({"lane": 1, "gap": 29.5, "speed": 16.0}).doomed == (0,)
    assert len(spawned({"lane": 1, "gap": 30.5, "speed": 16.0}).slots) == 1
    # the same slot in the next lane, or behind the ego, spawns: only the ego's own lane
    # ahead can doom the start
    assert len(spawned({"lane": 0, "gap": 5.0, "speed": 0.0}).slots) == 1
    assert len(spawned({"lane": 1, "gap": -5.0, "speed": 0.0}).slots) == 1
    # start = "any" spawns every slot as drawn (campaigns recorded before the rule)
    assert len(spawned({"lane": 1, "gap": 45.5, "speed": 0.0}, start="any").slots) == 1
    point = encode_free({"slots": [{"lane": 1, "gap": 45.5, "speed": 0.0}]})
    assert describe_free(point) == (
        "no HDV (the empty road); slots 0 dropped (inside the ego's fail-safe distance)"
    )
    with pytest.raises(ConfigError, match="start"):
        free_family({"start": "safe"})


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=FREE.ndim, max_size=FREE.ndim))
def test_no_slot_starts_a_scene_with_an_unavoidable_contact(u):
    """With the default start rule every vehicle ahead in the ego's lane is at least the
    ego's fail-safe distance away: braking at 6 m/s^2 at once, the ego stops behind it
    even if it brakes at 8 m/s^2 (checked here from the kinematics, not the model)."""
    scene = decode_free(FREE.from_unit(u))
    for s in scene.slots:
        if s.lane == 1 and s.offset > 0:
            bumper_gap = s.offset - LENGTH
            assert bumper_gap + s.speed**2 / 16.0 >= 24.0**2 / 12.0 - 1e-9


@settings(max_examples=60, deadline=None)
@given(st.lists(st.floats(0.0, 1.0), min_size=FREE.ndim, max_size=FREE.ndim))
def test_no_two_bodies_overlap_at_spawn(u):
    """Every spawned body keeps min_gap to the ego's and to every other in its lane."""
    scene = decode_free(FREE.from_unit(u))
    bodies = [(1, 0.0)] + [(s.lane, s.offset) for s in scene.slots]
    for i, (lane_i, x_i) in enumerate(bodies):
        for lane_j, x_j in bodies[i + 1 :]:
            if lane_i == lane_j:
                assert abs(x_i - x_j) >= LENGTH + 2.0 - 1e-9


def test_out_of_box_points_are_refused():
    point = FREE.benign_point()
    with pytest.raises(ConfigError, match=r"s0_gap must be in \[-60, 80\] m"):
        FREE.point({**point, "s0_gap": 81.0})
    with pytest.raises(ConfigError, match="s2_speed must be in"):
        FREE.point({**point, "s2_speed": -0.5})
    with pytest.raises(ConfigError, match="missing parameter"):
        FREE.point({k: v for k, v in point.items() if k != "s5_a19"})
    with pytest.raises(ConfigError, match="expected 144 parameters"):
        FREE.point([0.0] * 10)


@pytest.mark.parametrize(
    ("params", "message"),
    [
        ({"slots": 0}, r"free.slots: must be in \[1, 6\]"),
        ({"slots": 7}, r"free.slots: must be in \[1, 6\]"),
        ({"steps": 21}, "longer than the episode"),
        ({"min_gap": -1.0}, "overlap the ego"),
        ({"slot": 3}, "unknown key 'slot'"),
    ],
)
def test_bad_family_parameters_are_one_clear_error(params, message):
    with pytest.raises(ConfigError, match=message):
        get_family("free", None, params)


def test_a_hand_written_scene_with_bad_entries_is_refused():
    with pytest.raises(ConfigError, match=r"unknown meta-action 'BRAKE'"):
        encode_free({"slots": [{"lane": 0, "gap": 5.0, "speed": 3.0, "actions": ["BRAKE"]}]})
    with pytest.raises(ConfigError, match="longer than the 20 policy steps"):
        encode_free({"slots": [{"lane": 0, "gap": 5.0, "speed": 3.0, "actions": ["IDLE"] * 21}]})
    with pytest.raises(ConfigError, match=r"lane: must be in \[0, 2\]"):
        encode_free({"slots": [{"lane": 3, "gap": 5.0, "speed": 3.0}]})


def test_fewer_slots_and_steps_shrink_the_box():
    family = free_family({"slots": 2, "steps": 4})
    assert family.ndim == 2 * 4 + 2 * 4
    scene = decode_free(
        family.from_unit(np.full(family.ndim, 0.99)), params={"slots": 2, "steps": 4}
    )
    assert all(len(s.actions) == 4 for s in scene.slots)


def test_samplers_that_do_not_scale_refuse_the_family():
    assert samplers_for(FREE) == ["random", "sobol", "cem", "annealing", "hypothesis"]
    with pytest.raises(ConfigError, match="144 dimensions, more than the 32"):
        make_sampler("bayes", FREE, 10, 0)
    with pytest.raises(ConfigError, match="no longitudinal adversary"):
        make_sampler("cvxpy", FREE, 10, 0)
    assert SAMPLERS["bayes"].refusal(FAMILIES["cut_in"]) is None


def test_cem_draws_categories_uniformly_first_and_follows_the_elite():
    family = free_family({"slots": 1, "steps": 2})
    params = CEMParams(population=10, elite_fraction=0.2, smoothing=0.5, min_prob=0.02)
    sampler = CEMSampler(family, 100, 0, params)
    dims = list(family.names)
    a0 = dims.index("s0_a0")
    assert sampler.probs.shape == (4, 5)  # present, lane, a0, a1
    np.testing.assert_allclose(sampler.probs[0, :2], [0.5, 0.5])
    np.testing.assert_allclose(sampler.probs[2], [0.2] * 5)
    proposals = sampler.ask(10)
    # Only the categorical part differs from the Gaussian's density; at uniform cell
    # probabilities it contributes log(1 / (p_c * k)) = 0.
    # The two lowest robustness values have action cell 3 (LANE_LEFT) at step 0.
    cells = [family.dimensions[a0].category(p.point[a0]) for p in proposals]
    robustness = [0.0 if c == 3 else 10.0 for c in cells]
    order = np.argsort(robustness, kind="stable")
    sampler.tell(proposals, [Outcome(r) for r in robustness])
    elite_cells = [cells[i] for i in order[:2]]
    freq = np.bincount(elite_cells, minlength=5) / 2
    expected = np.maximum(0.5 * freq + 0.5 * 0.2, 0.02)
    np.testing.assert_allclose(sampler.probs[2], expected / expected.sum())


def test_cem_log_weights_are_uniform_over_proposal_density():
    """log_weight = -log q(u): at the start the cells are uniform (p_c k = 1, contributing
    0), so only the truncated Gaussians of the continuous coordinates (gap, speed) count."""
    from scipy.stats import truncnorm

    family = free_family({"slots": 1, "steps": 1})
    sampler = CEMSampler(family, 100, 3, CEMParams(population=4, init_std=0.5))
    a, b = (0.0 - 0.5) / 0.5, (1.0 - 0.5) / 0.5
    continuous = np.flatnonzero(family.categories == 0)
    assert [family.names[i] for i in continuous] == ["s0_gap", "s0_speed"]
    for proposal in sampler.ask(4):
        u = family.to_unit(dict(zip(family.names, proposal.point, strict=True)))
        log_q = truncnorm.logpdf(u[continuous], a, b, loc=0.5, scale=0.5).sum()
        assert proposal.log_weight == pytest.approx(-log_q)


def test_cem_refuses_a_floor_above_its_start():
    with pytest.raises(ConfigError, match="min_std: 0.6 is above init_std 0.5"):
        CEMParams(init_std=0.5, min_std=0.6)


def test_hypothesis_draws_categories_as_cell_centres():
    family = free_family({"slots": 1, "steps": 2})
    sampler = HypothesisSampler(family, 5, 0)
    seen = []
    try:
        for _ in range(5):
            (proposal,) = sampler.ask(1)
            seen.append(proposal.point)
            sampler.tell([proposal], [Outcome(1.0)])
    finally:
        sampler.close()
    for point in seen:
        for dim, value in zip(family.dimensions, point, strict=True):
            if dim.categories:
                assert value == pytest.approx(dim.cell_centre(dim.category(value)))


def test_an_evaluation_runs_the_scene_on_both_simulators_alike():
    point = encode_free({"slots": [{"lane": 1, "gap": 20.0, "speed": 10.0}]})
    hashes = {
        sim: run_request(make_request(FREE, point, simulator=sim)).trace_hash
        for sim in ("numpy", "highway")
    }
    assert hashes["numpy"] == hashes["highway"]


@pytest.mark.parametrize("sampler", ["random", "cem"])
def test_a_tiny_campaign_finds_and_replays_counterexamples(tmp_path, sampler):
    out = tmp_path / sampler
    # start = "any": scenes doomed by their spawn fail often enough for 24 evaluations
    config = CampaignConfig(
        family="free",
        family_params={"start": "any"},
        sampler=sampler,
        budget=24,
        seed=0,
        out=str(out),
        simulator="numpy",
        max_counterexamples=1,
        shrink_steps=2,
        sampler_params={"population": 12} if sampler == "cem" else {},
    )
    result = run_campaign(config, log=None)
    records = [json.loads(line) for line in (out / "evaluations.jsonl").read_text().splitlines()]
    assert len(records) == 24 and result.evaluations == 24
    assert result.failures == sum(r["failed"] for r in records)
    assert result.failures > 0, "the box holds ego-at-fault scenes for the greedy ego"
    assert result.failure_rate is not None
    assert result.failure_rate["method"] == (
        "clopper-pearson" if sampler == "random" else "importance-sampling"
    )
    (path,) = [p for p in result.counterexamples if "shrunk" in p.name] or result.counterexamples
    record = load_counterexample(path)  # validates the scene against its point
    assert record["family"] == "free"
    assert replay_counterexample(path).matches
    for simulator in ("numpy", "highway"):
        evaluation = run_request(on_simulator(request_of(record), simulator))
        assert evaluation.failed and evaluation.trace_hash == record["trace_hash"]


@pytest.mark.parametrize("sampler", ["sobol", "annealing", "hypothesis"])
def test_every_sampler_that_scales_searches_the_box(tmp_path, sampler):
    family = free_family({"slots": 2, "steps": 3})
    config = CampaignConfig(
        family="free",
        family_params={"slots": 2, "steps": 3},
        sampler=sampler,
        budget=3,
        seed=1,
        out=str(tmp_path / sampler),
        simulator="numpy",
        max_counterexamples=0,
    )
    result = run_campaign(config, log=None)
    records = [
        json.loads(line)
        for line in (tmp_path / sampler / "evaluations.jsonl").read_text().splitlines()
    ]
    assert result.evaluations == len(records) == 3
    for record in records:
        point = family.point(record["point"])  # inside the box, every coordinate named
        assert len(point) == family.ndim == 2 * 4 + 2 * 3


def test_a_campaign_recorded_before_the_start_rule_resumes_with_start_any(tmp_path):
    out = tmp_path / "old"
    params = {"slots": 2, "steps": 3}

    def config(**extra):
        return CampaignConfig(
            family="free",
            family_params={**params, **extra},
            budget=3,
            seed=0,
            out=str(out),
            simulator="numpy",
            max_counterexamples=0,
        )

    # a new campaign writes its start rule out, the default included
    run_campaign(config(), log=None, max_new=1)
    saved = json.loads((out / "campaign.json").read_text())
    assert saved["family_params"] == {**params, "start": "plausible"}
    # a campaign recorded before the rule holds no start: its scenes spawned every slot
    (out / "campaign.json").unlink()
    (out / "evaluations.jsonl").unlink()
    run_campaign(config(start="any"), log=None, max_new=1)
    saved = json.loads((out / "campaign.json").read_text())
    saved["family_params"].pop("start")
    saved.pop("format_version")  # format version 1, as campaigns were written then,
    from verification.campaign import _scenario_digest_v1  # with version 1's digest

    base = CampaignConfig(family="free", family_params={**params, "start": "any"})._base()
    saved["scenario_sha256"] = _scenario_digest_v1(base)
    (out / "campaign.json").write_text(json.dumps(saved))
    match = r"family_params .*'start': 'any'.*'start': 'plausible'.*--family-param start=any"
    with pytest.raises(ConfigError, match=match):
        run_campaign(config(), log=None)
    result = run_campaign(config(start="any"), log=None)  # read as what it was
    assert result.evaluations == 3 and result.new_evaluations == 2
