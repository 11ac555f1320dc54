"""Verification of the ego's safety stack: specs with robustness values, adversarial
manoeuvre families, samplers and falsification campaigns (VerifAI's architecture: a feature
space, interchangeable samplers, a monitor returning robustness, error tables).

Public names::

    Trace, hash_states                                  # what an episode recorded
    SPECS, SpecParams, ResponsibilityParams, check_spec, robustness, responsibility
    FAMILIES, ManoeuvreFamily, Dimension, get_family    # box-bounded manoeuvres
    GreedyEgo, greedy_action, make_ego                  # the ego under test
    evaluate_point(family, point, scenario, seed, ego, shield, spec) -> Evaluation
    evaluate_commands(family, commands, ...) -> Evaluation
    SAMPLERS, Sampler, Proposal, Outcome, make_sampler  # random sobol cem annealing hypothesis bayes cvxpy
    CampaignConfig, run_campaign(config) -> CampaignResult
    replay(file, gif=None) -> bool, replay_counterexample, load_counterexample
    counterexample_tests(folder)                        # verification.pytest_plugin

Command line: ``python -m verification falsify|replay|bench`` (the functions behind them
are in `verification.cli`: ``add_falsify_parser``, ``add_replay_parser``, ``bench_falsify``,
``format_falsify_table``). See ``docs/verification.md``.

Importing this package is cheap; the simulator, cvxpy and matplotlib load when used.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from marl_ribppo.egos import GreedyEgo, greedy_action, make_ego
    from verification.campaign import CampaignConfig, CampaignResult, run_campaign
    from verification.evaluate import Evaluation, evaluate_commands, evaluate_point
    from verification.families import FAMILIES, Dimension, ManoeuvreFamily, get_family
    from verification.pytest_plugin import counterexample_tests
    from verification.replay import load_counterexample, replay, replay_counterexample
    from verification.samplers import SAMPLERS, Outcome, Proposal, Sampler, make_sampler
    from verification.specs import (
        SPECS,
        ResponsibilityParams,
        SpecParams,
        check_spec,
        responsibility,
        robustness,
    )
    from verification.trace import Trace, hash_states

_LAZY = {
    "CampaignConfig": "verification.campaign",
    "CampaignResult": "verification.campaign",
    "run_campaign": "verification.campaign",
    "GreedyEgo": "marl_ribppo.egos",
    "greedy_action": "marl_ribppo.egos",
    "make_ego": "marl_ribppo.egos",
    "Evaluation": "verification.evaluate",
    "evaluate_commands": "verification.evaluate",
    "evaluate_point": "verification.evaluate",
    "FAMILIES": "verification.families",
    "Dimension": "verification.families",
    "ManoeuvreFamily": "verification.families",
    "get_family": "verification.families",
    "counterexample_tests": "verification.pytest_plugin",
    "load_counterexample": "verification.replay",
    "replay": "verification.replay",
    "replay_counterexample": "verification.replay",
    "SAMPLERS": "verification.samplers",
    "Outcome": "verification.samplers",
    "Proposal": "verification.samplers",
    "Sampler": "verification.samplers",
    "make_sampler": "verification.samplers",
    "SPECS": "verification.specs",
    "ResponsibilityParams": "verification.specs",
    "SpecParams": "verification.specs",
    "check_spec": "verification.specs",
    "responsibility": "verification.specs",
    "robustness": "verification.specs",
    "Trace": "verification.trace",
    "hash_states": "verification.trace",
}

__all__ = [
    "FAMILIES",
    "SAMPLERS",
    "SPECS",
    "CampaignConfig",
    "CampaignResult",
    "Dimension",
    "Evaluation",
    "GreedyEgo",
    "ManoeuvreFamily",
    "Outcome",
    "Proposal",
    "ResponsibilityParams",
    "Sampler",
    "SpecParams",
    "Trace",
    "check_spec",
    "counterexample_tests",
    "evaluate_commands",
    "evaluate_point",
    "get_family",
    "greedy_action",
    "hash_states",
    "load_counterexample",
    "make_ego",
    "make_sampler",
    "replay",
    "replay_counterexample",
    "responsibility",
    "robustness",
    "run_campaign",
]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'verification' has no attribute {name!r}")
