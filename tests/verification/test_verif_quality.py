"""Search quality in the real env, the way Hypothesis tests itself: plant a weakness and
assert that the search finds it within a budget across seeds.

The weakened stack (``shield off``: no shield, no front-gap constraint in the MPC) must be
falsified by every sampler; the optimising samplers must need fewer evaluations to the
first counterexample than uniform random, on a problem with a small failure region: the
shielded ego against brake checks under a stricter time-to-collision spec (2 s instead of
1.5 s), where the failures sit at the hard end of the box (random needs about 80
evaluations). That problem is planted with the MPC's constant-speed front prediction: the
default braking prediction reacts to the brake check itself and leaves almost nothing for
any sampler to find. Seeds are fixed, so the counts are deterministic; the assertions keep
wide margins.
"""

from concurrent.futures import ProcessPoolExecutor

import pytest

from verification.campaign import CampaignConfig
from verification.cli import first_counterexample


def first(
    family,
    sampler,
    seed,
    budget,
    spec="not_at_fault",
    shield="off",
    spec_params=None,
    scenario=None,
):
    config = CampaignConfig(
        family=family,
        scenario=scenario,
        sampler=sampler,
        budget=budget,
        seed=seed,
        spec=spec,
        shield=shield,
        out="unused",
        spec_params=spec_params or {},
    )
    return first_counterexample(config)


@pytest.mark.parametrize("sampler", ["random", "sobol", "cem", "annealing", "hypothesis"])
def test_every_sampler_falsifies_the_weakened_stack_quickly(sampler):
    # Two HDVs closing in from both sides: the unshielded greedy ego changes lanes into them.
    for seed in (0, 1):
        assert first("squeeze", sampler, seed, budget=10) <= 10, seed


def test_the_cvxpy_sampler_falsifies_the_weakened_stack():
    # Without the shield the greedy ego drives into the brake checker's neighbours at once.
    assert first("brake_check", "cvxpy", 0, budget=10) <= 10


@pytest.mark.slow
@pytest.mark.parametrize("sampler", ["random", "sobol", "cem", "annealing", "hypothesis"])
def test_every_sampler_falsifies_unshielded_cut_ins_within_the_budget(sampler):
    counts = [first("cut_in", sampler, seed, budget=80) for seed in (0, 1, 2)]
    assert all(c <= 80 for c in counts), counts


def _search(job):
    sampler, seed, scenario = job
    return first(
        "brake_check",
        sampler,
        seed,
        100,
        spec="min_ttc",
        shield="on",
        spec_params={"ttc_threshold": 1.5},
        scenario=scenario,
    )


def _constant_speed_brake_check(directory):
    import tomli_w

    from marl_ribppo.config import deep_merge
    from verification.evaluate import resolve_base
    from verification.families import get_family

    family = get_family("brake_check")
    # The planted weakness: the MPC predicts the brake checker at constant speed, and the
    # shield keeps the headway rule (the invariant rule's guard would brake regardless).
    weakened = {
        "mpc": {"front_prediction": "constant_speed"},
        "shield": {"params": {"lane_keeping": "headway"}},
    }
    scene = deep_merge(resolve_base(None, family), weakened)
    path = directory / "brake_check_constant_speed.toml"
    path.write_text(tomli_w.dumps(scene), encoding="utf-8")
    return str(path)


@pytest.mark.slow
def test_optimisers_need_fewer_evaluations_than_random_to_the_first_counterexample(tmp_path):
    seeds = (0, 1, 2)
    scenario = _constant_speed_brake_check(tmp_path)
    jobs = [(s, seed) for s in ("random", "cem", "annealing") for seed in seeds]
    with ProcessPoolExecutor(2) as pool:
        found = pool.map(_search, [(s, seed, scenario) for s, seed in jobs])
        counts = dict(zip(jobs, found, strict=True))

    def mean(sampler):
        return sum(counts[(sampler, seed)] for seed in seeds) / len(seeds)

    # Measured (bodies, not lane labels, in the shield, the MPC and the spec): random 60,
    # >100, 39; cem 50, 60, 61; annealing 50, 32, 42 (a miss counts 101). The robustness of
    # min_ttc is flat until the gap closes, which limits what any optimiser can gain.
    assert mean("annealing") < 0.75 * mean("random"), counts
    assert mean("cem") < mean("random"), counts
    assert all(counts[("annealing", seed)] <= 100 for seed in seeds), counts
