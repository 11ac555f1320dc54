"""A generated corpus of malformed inputs: scenario files, API calls, CLI flags,
checkpoints, counterexample (replay) files, run or campaign directories, files a command
reads or writes (``--config`` and spec files, symbolic links as outputs), and file-system
faults done in-process (a read-only file system, a full disk).

Every case names what its error message must contain. `tests/test_corpus.py` runs each
one (in-process, through ``marl_ribppo.cli.main`` for the command-line cases) and asserts
the exit code or exception type, a one-line message containing that name, no traceback,
and nothing written or changed on disk.
"""

from __future__ import annotations

import copy
import json
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any


@dataclass(frozen=True)
class ScenarioCase:
    """A scenario file (a name, then ``text``) that `scenarios validate` rejects."""

    id: str
    text: str
    names: str
    """What the one-line message must contain."""


SCENARIO_CASES = [
    ScenarioCase("inf_reward_weight", "[reward]\ncollision = inf\n", "reward.collision"),
    ScenarioCase("nan_reward_constant", "[reward]\nconstant = nan\n", "reward.constant"),
    ScenarioCase("ego_beyond_the_road", "road_length = 5000.0\n[ego]\nx = 99999.0\n", "ego.x"),
    ScenarioCase("ego_at_infinity", "[ego]\nx = inf\n", "ego.x"),
    ScenarioCase("huge_frame_stack", "[image]\nframe_stack = 100000\n", "image.frame_stack"),
    ScenarioCase("huge_image_extent", "[image]\nahead = 100000.0\n", "image.ahead"),
    ScenarioCase("huge_image_pixels", "[image]\nres_x = 0.01\n", "image"),
    ScenarioCase(
        "learned_policy_without_its_run",
        '[[hdv]]\nlane = 0\nx = 30.0\npolicy = "learned"\nparams = { run = "no/such/run" }\n',
        "params.run",
    ),
    ScenarioCase("unknown_key", "lane_cuont = 3\n", "lane_cuont"),
    ScenarioCase("string_lane_count", "lane_count = 'three'\n", "lane_count"),
    ScenarioCase("lane_width_out_of_range", "lane_width = 40.0\n", "lane_width"),
    ScenarioCase("negative_duration", "duration = -1.0\n", "duration"),
    ScenarioCase("policy_frequency_not_dividing", "policy_frequency = 3\n", "policy_frequency"),
    ScenarioCase("hdv_lane_off_the_road", "[[hdv]]\nlane = 5\nx = 30.0\n", "hdv[0].lane"),
    ScenarioCase(
        "unknown_hdv_policy", "[[hdv]]\nlane = 0\nx = 30.0\npolicy = 'teleport'\n", "teleport"
    ),
    ScenarioCase(
        "policy_parameter_out_of_range",
        "[[hdv]]\nlane = 0\nx = 30.0\npolicy = 'brake_check'\nparams = { deceleration = 30.0 }\n",
        "params.deceleration",
    ),
    ScenarioCase(
        "idm_parameter_out_of_range",
        "[[hdv]]\nlane = 0\nx = 30.0\nidm = { time_wanted = -2.0 }\n",
        "idm.time_wanted",
    ),
    ScenarioCase("malformed_toml", "[ego\nlane = 1\n", "malformed TOML"),
    ScenarioCase("unknown_shield_mode", "[shield]\nmode = 'always'\n", "shield.mode"),
    ScenarioCase(
        "overlapping_spawns", "[[hdv]]\nlane = 1\nx = [2.0, 3.0]\n", "can overlap at spawn"
    ),
    ScenarioCase(
        "too_many_hdvs",
        "[ego]\nx = 400.0\n"
        + "".join(f"[[hdv]]\nlane = {i % 3}\nx = {10.0 * (i // 3) - 300.0}\n" for i in range(66)),
        "at most 64 HDVs",
    ),
    ScenarioCase("mpc_horizon_zero", "[mpc]\nhorizon = 0\n", "mpc.horizon"),
    ScenarioCase("negative_risk_reach", "[risk]\nxi_x = -1.0\n", "risk.xi_x"),
    ScenarioCase("speed_range_reversed", "[ego]\nspeed = [30.0, 20.0]\n", "ego.speed"),
    ScenarioCase("hdv_off_the_road", "[[hdv]]\nlane = 0\nx = -500.0\n", "hdv[0].x"),
    ScenarioCase("no_observed_vehicles", "[observation]\nvehicles_count = 0\n", "vehicles_count"),
    ScenarioCase("boolean_lane_count", "lane_count = true\n", "lane_count"),
    ScenarioCase("unknown_simulator", "simulator = 'bullet'\n", "simulator"),
]


def scenario_text(case: ScenarioCase) -> str:
    """The file of a case: a name, then the case's keys and tables."""
    return 'name = "mine"\n' + case.text


# --------------------------------------------------------------------------- API calls


@dataclass(frozen=True)
class ApiCase:
    """A call that must raise ``error`` with a message containing ``names``."""

    id: str
    call: Callable[[], Any]
    error: type[BaseException]
    names: str


def _env(**kwargs: Any) -> Any:
    import marl_ribppo

    return marl_ribppo.parallel_env("normal", **kwargs)


def _reset(seed: Any) -> Any:
    env = _env()
    return env.reset(seed=seed)


def _step(actions: Any) -> Any:
    env = _env(seed=0)
    env.reset()
    return env.step(actions)


PILEUP = {
    "name": "pileup",
    "ego": {"lane": 2},
    "hdv": [
        {"lane": 0, "x": 0.0, "speed": 30.0, "policy": "external"},
        {"lane": 0, "x": 12.0, "speed": 15.0, "policy": "external"},
    ],
}
"""Two HDV agents in lane 0, the rear one fast: FASTER / SLOWER crash them in one step while
the ego drives on alone."""


def _act_for_departed_agent() -> Any:
    import marl_ribppo

    env = marl_ribppo.parallel_env(PILEUP, seed=0)
    env.reset(seed=0)
    env.step({"ego_0": 1, "hdv_0": 3, "hdv_1": 4})
    assert env.agents == ["ego_0"], env.agents
    return env.step({"ego_0": 1, "hdv_0": 99})


def _state(**changes: Any) -> Any:
    from marl_ribppo import TrafficState

    kwargs: dict[str, Any] = {"x": [0.0, 20.0], "y": [4.0, 4.0], "vx": [24.0, 22.0]}
    kwargs.update(changes)
    return TrafficState(**kwargs)


def _shield_check(state: Any, action: int = 2, target_lane: Any = None) -> Any:
    from marl_ribppo.shield import SafetyShield

    return SafetyShield().check(state, action, target_lane=target_lane)


def _altered_state() -> Any:
    state = _state(x=[0.0, 20.0, 5.0], y=[4.0, 4.0, 8.0], vx=[24.0, 22.0, 24.0])
    x = state.x
    x.setflags(write=True)
    x[2] = math.nan  # a neighbour's position, altered after validation
    return state


def _altered_heading() -> Any:
    # A lane change the clean state forbids (target_gap); a NaN heading must not let it pass.
    state = _state(x=[0.0, 38.5, 14.8], y=[4.0, 8.4, 7.8], vx=[25.0, 13.4, 28.0])
    heading = state.heading
    heading.setflags(write=True)
    heading[1:] = math.nan
    return state


def _make_sampler(params: dict[str, Any]) -> Any:
    from verification.families import get_family
    from verification.samplers import make_sampler

    return make_sampler("cem", get_family("cut_in"), 10, 0, params)


def _load_scenario(**overrides: Any) -> Any:
    from marl_ribppo.scenario import load_scenario

    return load_scenario("normal", **overrides)


def _api_cases() -> list[ApiCase]:
    from marl_ribppo.config import ConfigError
    from marl_ribppo.mpc import MPCParams
    from marl_ribppo.shield import ShieldParams

    inf = float("inf")
    return [
        ApiCase("parallel_env_none", lambda: _env_of(None), ConfigError, "scenario"),
        ApiCase("parallel_env_int", lambda: _env_of(5), ConfigError, "scenario"),
        ApiCase("parallel_env_list", lambda: _env_of(["normal"]), ConfigError, "scenario"),
        ApiCase("negative_seed", lambda: _env(seed=-1), ValueError, "seed"),
        ApiCase("fractional_seed", lambda: _env(seed=1.5), TypeError, "seed"),
        ApiCase("string_reset_seed", lambda: _reset("x"), TypeError, "seed"),
        ApiCase("fractional_reset_seed", lambda: _reset(1.5), TypeError, "seed"),
        ApiCase("boolean_max_cycles", lambda: _env(max_cycles=True), ValueError, "max_cycles"),
        ApiCase("step_none", lambda: _step(None), TypeError, "actions"),
        ApiCase("step_list", lambda: _step([1, 1, 1]), TypeError, "actions"),
        ApiCase("infinite_action", lambda: _step({"ego_0": inf}), ValueError, "ego_0"),
        ApiCase("action_out_of_range", lambda: _step({"ego_0": 99}), ValueError, "ego_0"),
        ApiCase("departed_agent_bad_action", _act_for_departed_agent, ValueError, "hdv_0"),
        ApiCase("state_of_strings", lambda: _state(x=["a", "b"]), ValueError, "TrafficState.x"),
        ApiCase("state_nan_lane", lambda: _state(lane=[1, math.nan]), ValueError, "lane"),
        ApiCase("state_lane_off_road", lambda: _state(lane=[1, 7]), ValueError, "lane"),
        ApiCase("state_fractional_lane", lambda: _state(lane=[1, 0.5]), ValueError, "lane"),
        ApiCase(
            "state_fractional_lane_count", lambda: _state(lane_count=2.5), ValueError, "lane_count"
        ),
        ApiCase("state_nan_time", lambda: _state(time=math.nan), ValueError, "time"),
        ApiCase("state_infinite_lane_width", lambda: _state(lane_width=inf), ValueError, "width"),
        ApiCase("state_2d_arrays", lambda: _state(x=[[0.0, 20.0]]), ValueError, "TrafficState.x"),
        ApiCase("shield_on_a_dict", lambda: _shield_check({"x": [0.0]}), TypeError, "state"),
        ApiCase(
            "shield_target_lane_off_road",
            lambda: _shield_check(_state(), target_lane=-1),
            ValueError,
            "target_lane",
        ),
        ApiCase("shield_altered_state", lambda: _shield_check(_altered_state()), ValueError, "x"),
        ApiCase(
            "shield_altered_heading",
            lambda: _shield_check(_altered_heading()),
            ValueError,
            "heading",
        ),
        ApiCase(
            "infinite_reward_weight",
            lambda: _load_scenario(reward={"collision": inf}),
            ConfigError,
            "reward.collision",
        ),
        ApiCase(
            "shield_params_string", lambda: ShieldParams(n_samples="10"), ConfigError, "n_samples"
        ),  # type: ignore[arg-type]
        ApiCase("mpc_horizon_zero", lambda: MPCParams(horizon=0), ConfigError, "horizon"),
        ApiCase(
            "sampler_param_typo", lambda: _make_sampler({"populaton": 5}), ConfigError, "populaton"
        ),
        ApiCase("unknown_simulator", lambda: _env(simulator="bullet"), ConfigError, "simulator"),
    ]


def _env_of(scenario: Any) -> Any:
    import marl_ribppo

    return marl_ribppo.parallel_env(scenario)


# --------------------------------------------------------------------------- CLI flags


@dataclass(frozen=True)
class CliCase:
    """``marl-ribppo`` arguments (``{tmp}``, ``{file}``, ``{run}``, ``{cx}`` filled in) that
    exit with ``code`` and one error line containing ``names``."""

    id: str
    argv: tuple[str, ...]
    names: str
    code: int = 2


MATRIX_OF_THE_RUN = ("matrix", "--egos", "{run}", "--opponents", "idm", "--episodes", "1")
LONG = "{tmp}/" + "x" * 300
"""An output path whose last name is over the 255 bytes a file name may have."""
CLI_CASES = [
    CliCase("simulate_negative_seed", ("simulate", "--seed", "-1"), "--seed"),
    CliCase("evaluate_negative_seed", ("evaluate", "{run}", "--seed", "-1"), "--seed"),
    CliCase("simulate_zero_max_cycles", ("simulate", "--max-cycles", "0"), "--max-cycles"),
    CliCase("simulate_negative_max_cycles", ("simulate", "--max-cycles", "-5"), "--max-cycles"),
    CliCase("simulate_json_is_a_directory", ("simulate", "--json", "{tmp}"), "--json"),
    CliCase("simulate_gif_under_a_file", ("simulate", "--gif", "{file}/x.gif"), "--gif"),
    CliCase("simulate_zero_episodes", ("simulate", "--episodes", "0"), "--episodes"),
    CliCase("evaluate_negative_episodes", ("evaluate", "{run}", "--episodes", "-1"), "--episodes"),
    CliCase("train_out_is_a_file", ("train", "--out", "{file}", "--total-steps", "8"), "--out"),
    CliCase("falsify_out_is_a_file", ("falsify", "--family", "cut_in", "--out", "{file}"), "--out"),
    CliCase("unknown_flag_before_command", ("--bogus",), "--bogus"),
    CliCase(
        "falsify_family_typo",
        ("falsify", "--family", "cutin", "--out", "{tmp}/c"),
        "did you mean 'cut_in'",
    ),
    CliCase(
        "falsify_unknown_family",
        ("falsify", "--family", "zzz", "--out", "{tmp}/c"),
        "valid families",
    ),
    CliCase(
        "falsify_sampler_param_typo",
        (
            "falsify",
            "--family",
            "cut_in",
            "--sampler",
            "cem",
            "--out",
            "{tmp}/c",
            "--sampler-param",
            "populaton=5",
        ),
        "populaton",
    ),
    CliCase(
        "falsify_sampler_param_not_an_assignment",
        (
            "falsify",
            "--family",
            "cut_in",
            "--sampler",
            "cem",
            "--out",
            "{tmp}/c",
            "--sampler-param",
            "population",
        ),
        "--sampler-param",
    ),
    CliCase(
        "falsify_param_for_a_sampler_without_any",
        ("falsify", "--family", "cut_in", "--out", "{tmp}/c", "--sampler-param", "x=1"),
        "takes no parameters",
    ),
    CliCase(
        "matrix_heatmap_not_an_image",
        ("matrix", "--egos", "greedy", "--episodes", "1", "--out", "{tmp}/m.txt"),
        "does not end in .png",
    ),
    CliCase("replay_gif_not_a_gif", ("replay", "{cx}", "--gif", "{tmp}/o.json"), "end in .gif"),
    CliCase("simulate_gif_not_a_gif", ("simulate", "--gif", "{tmp}/o.png"), "end in .gif"),
    CliCase(
        "matrix_no_opponents", ("matrix", "--egos", "greedy", "--opponents", ","), "--opponents"
    ),
    CliCase(
        "matrix_empty_opponents", ("matrix", "--egos", "greedy", "--opponents", ""), "--opponents"
    ),
    CliCase(
        "robust_train_sampler_typo",
        ("robust-train", "--campaign-sampler", "cme", "--out", "{tmp}/r"),
        "did you mean 'cem'",
    ),
    CliCase(
        "falsify_zero_budget",
        ("falsify", "--family", "cut_in", "--budget", "0", "--out", "{tmp}/c"),
        "--budget",
    ),
    CliCase("simulate_unknown_scenario", ("simulate", "--scenario", "nope"), "nope"),
    CliCase("simulate_unknown_hdv_policy", ("simulate", "--hdv-policy", "teleport"), "teleport"),
    CliCase(
        "train_zero_steps",
        ("train", "--algo", "ppo", "--total-steps", "0", "--out", "{tmp}/r"),
        "total_steps",
    ),
    CliCase("train_resume_missing", ("train", "--resume", "{tmp}/none"), "--resume"),
    CliCase("bench_zero_steps", ("bench", "env", "--steps", "0"), "--steps"),
    CliCase("plot_curves_without_runs", ("plot", "curves", "--out", "{tmp}/c.png"), "plot curves"),
    CliCase(
        "plot_example_seeds_not_for_curves",
        ("plot", "curves", "{tmp}", "--example-seeds", "3"),
        "--example-seeds are for 'plot study' only",
    ),
    CliCase(
        "plot_study_one_example_seed",
        ("plot", "study", "{tmp}", "--example-seeds", "1"),
        "--example-seeds: must be at least 2, got 1",
    ),
    CliCase("render_obs_negative_step", ("render-obs", "--step", "-1"), "--step"),
    CliCase("run_zero_steps", ("run", "--total-steps", "0", "--out", "{tmp}/m"), "--total-steps"),
    CliCase("evaluate_json_is_a_directory", ("evaluate", "{run}", "--json", "{tmp}"), "--json"),
    CliCase("replay_gif_is_a_directory", ("replay", "{cx}", "--gif", "{tmp}"), "--gif"),
    CliCase("scenario_validate_without_file", ("scenarios", "validate"), "needs a FILE"),
    CliCase(
        "falsify_unknown_simulator",
        ("falsify", "--family", "cut_in", "--simulator", "bullet", "--out", "{tmp}/c"),
        "--simulator",
    ),
    CliCase(
        "matrix_json_over_its_egos_config",
        (*MATRIX_OF_THE_RUN, "--json", "{run}/config.toml"),
        "config.toml lies inside the ego run",
    ),
    CliCase(
        "matrix_heatmap_inside_its_ego_run",
        (*MATRIX_OF_THE_RUN, "--out", "{run}/matrix.png"),
        "matrix.png lies inside the ego run",
    ),
    CliCase(
        "adversary_evaluate_json_inside_its_ego_run",
        ("adversary", "evaluate", "{tmp}/adversary", "--ego", "{run}", "--json", "{run}/a.json"),
        "a.json lies inside the ego run",
    ),
    # Outputs that cannot be written, refused before any work (names over 255 bytes).
    *(
        CliCase(f"{name}_name_too_long", (*argv, LONG + suffix), "longer than a file name may be")
        for name, argv, suffix in (
            ("train_out", ("train", "--total-steps", "8", "--out"), ""),
            ("falsify_out", ("falsify", "--family", "cut_in", "--budget", "1", "--out"), ""),
            ("adversary_train_out", ("adversary", "train", "--ego", "greedy", "--out"), ""),
            ("robust_train_out", ("robust-train", "--out"), ""),
            ("matrix_json", (*MATRIX_OF_THE_RUN, "--json"), ".json"),
            ("matrix_heatmap", (*MATRIX_OF_THE_RUN, "--out"), ".png"),
            ("simulate_json", ("simulate", "--json"), ".json"),
        )
    ),
    # A run of the other kind where one kind is read or written.
    CliCase(
        "adversary_train_out_is_an_ego_run",
        ("adversary", "train", "--ego", "greedy", "--out", "{run}"),
        "holds an ego run (marl-ribppo train), not an adversary run",
    ),
    CliCase(
        "adversary_evaluate_of_an_ego_run",
        ("adversary", "evaluate", "{run}", "--episodes", "1"),
        "holds an ego run (marl-ribppo train), not an adversary run",
    ),
    CliCase(
        "adversary_train_against_no_run",
        ("adversary", "train", "--ego", "{tmp}/none", "--out", "{tmp}/a"),
        "/none' is neither a scripted ego",
    ),
    # matrix opponents of the user's own scenes.
    CliCase(
        "matrix_opponent_scenario_missing",
        ("matrix", "--egos", "greedy", "--opponents", "scenario:{tmp}/none.toml"),
        "opponent 'scenario:",
    ),
    CliCase(
        "matrix_opponent_scenario_empty",
        ("matrix", "--egos", "greedy", "--opponents", "scenario:"),
        "give a scenario file or name after 'scenario:'",
    ),
    CliCase(
        "matrix_opponent_scenario_unknown_name",
        ("matrix", "--egos", "greedy", "--opponents", "scenario:nromal"),
        "unknown scenario 'nromal'",
    ),
    CliCase(
        "matrix_opponent_scenario_malformed",
        ("matrix", "--egos", "greedy", "--opponents", "scenario:{file}"),
        "opponent 'scenario:",
    ),
]

# Every sub-command's flags: numbers out of range (0, negative, NaN, infinite, huge), values
# of the wrong type, unknown choices (argparse's, or the dataclass's with the nearest name),
# flags that exclude each other, and outputs that cannot be written.
TRAIN_OUT = ("train", "--out", "{tmp}/r")
ADVERSARY_TRAIN = ("adversary", "train", "--ego", "greedy", "--out", "{tmp}/a")
FALSIFY_CUT_IN = ("falsify", "--family", "cut_in", "--out", "{tmp}/c")
ROBUST = ("robust-train", "--out", "{tmp}/r")
MATRIX_IDM = ("matrix", "--egos", "greedy", "--opponents", "idm", "--episodes", "1")
NO_ADVERSARY = ("adversary", "evaluate", "{tmp}/none")
CLI_CASES += [
    # simulate
    CliCase("simulate_nan_episodes", ("simulate", "--episodes", "nan"), "--episodes"),
    CliCase("simulate_seed_not_a_number", ("simulate", "--seed", "abc"), "--seed"),
    CliCase("simulate_fractional_max_cycles", ("simulate", "--max-cycles", "1.5"), "--max-cycles"),
    CliCase("simulate_unknown_ego", ("simulate", "--ego", "idel"), "invalid choice: 'idel'"),
    CliCase("simulate_shield_on_is_not_a_mode", ("simulate", "--shield", "on"), "--shield"),
    CliCase("simulate_unknown_simulator", ("simulate", "--simulator", "bullet"), "--simulator"),
    CliCase("simulate_json_under_a_file", ("simulate", "--json", "{file}/o.json"), "is a file"),
    CliCase("simulate_extra_positional", ("simulate", "extra"), "unrecognized arguments: extra"),
    # evaluate
    CliCase("evaluate_zero_episodes", ("evaluate", "{run}", "--episodes", "0"), "--episodes"),
    CliCase(
        "evaluate_episodes_not_a_number", ("evaluate", "{run}", "--episodes", "x"), "--episodes"
    ),
    CliCase("evaluate_nan_seed", ("evaluate", "{run}", "--seed", "nan"), "--seed"),
    CliCase("evaluate_unknown_shield", ("evaluate", "{run}", "--shield", "maybe"), "--shield"),
    CliCase("evaluate_unknown_policy", ("evaluate", "{run}", "--policy", "best"), "--policy"),
    CliCase(
        "evaluate_unknown_front_gap", ("evaluate", "{run}", "--front-gap", "mid"), "--front-gap"
    ),
    CliCase("evaluate_gif_not_a_gif", ("evaluate", "{run}", "--gif", "{tmp}/o.png"), "end in .gif"),
    CliCase(
        "evaluate_gif_under_a_file", ("evaluate", "{run}", "--gif", "{file}/o.gif"), "is a file"
    ),
    CliCase(
        "evaluate_json_under_a_file", ("evaluate", "{run}", "--json", "{file}/o.json"), "is a file"
    ),
    CliCase(
        "evaluate_json_name_too_long",
        ("evaluate", "{run}", "--json", LONG + ".json"),
        "longer than a file name may be",
    ),
    CliCase(
        "evaluate_unknown_scenario",
        ("evaluate", "{run}", "--scenario", "nope", "--episodes", "1"),
        "unknown scenario 'nope'",
    ),
    CliCase("evaluate_no_run_directory", ("evaluate", "{tmp}/none"), "not a run directory"),
    CliCase("evaluate_a_file", ("evaluate", "{file}"), "not a run directory"),
    CliCase("evaluate_without_a_run", ("evaluate",), "required: run_dir"),
    # train: every TrainConfig bound, named by flag and field
    *(
        CliCase(f"train_{name}", (*TRAIN_OUT, *flags), names)
        for name, flags, names in (
            ("nan_learning_rate", ("--learning-rate", "nan"), "--learning-rate"),
            ("zero_learning_rate", ("--learning-rate", "0"), "must be > 0.0"),
            ("infinite_learning_rate", ("--learning-rate", "inf"), "must be a finite number"),
            ("learning_rate_a_word", ("--learning-rate", "fast"), "invalid float value"),
            ("gamma_above_one", ("--gamma", "1.5"), "--gamma (train.gamma)"),
            ("negative_gae_lambda", ("--gae-lambda=-0.1",), "--gae-lambda (train.gae_lambda)"),
            ("zero_envs", ("--num-envs", "0"), "--num-envs (train.num_envs)"),
            ("huge_envs", ("--num-envs", "100000"), "must be in [1, 64], got 100000"),
            ("frame_stack_above_16", ("--frame-stack", "17"), "--frame-stack"),
            ("zero_torch_threads", ("--torch-threads", "0"), "--torch-threads"),
            ("zero_clip_coef", ("--clip-coef", "0"), "--clip-coef"),
            ("negative_max_grad_norm", ("--max-grad-norm=-1",), "--max-grad-norm"),
            ("negative_ent_coef", ("--ent-coef=-0.5",), "--ent-coef"),
            ("nan_vf_coef", ("--vf-coef", "nan"), "--vf-coef (train.vf_coef)"),
            ("negative_target_kl", ("--target-kl=-1",), "--target-kl"),
            ("zero_checkpoint_every", ("--checkpoint-every", "0"), "--checkpoint-every"),
            ("negative_seed", ("--seed=-1",), "--seed (train.seed)"),
            ("negative_max_cycles", ("--max-cycles=-1",), "--max-cycles"),
            ("zero_num_steps", ("--num-steps", "0"), "--num-steps"),
            ("zero_update_epochs", ("--update-epochs", "0"), "--update-epochs"),
            ("zero_minibatches", ("--num-minibatches", "0"), "--num-minibatches"),
            ("steps_a_word", ("--total-steps", "many"), "--total-steps"),
            ("steps_in_exponent_notation", ("--total-steps", "1e5"), "invalid int value: '1e5'"),
            (
                "anneal_start_past_the_budget",
                ("--anneal-start", "100", "--total-steps", "50"),
                "below total_steps",
            ),
            ("algo_typo", ("--algo", "ppoo"), "did you mean 'ppo'"),
            ("unknown_front_gap", ("--front-gap", "maybe"), "--front-gap (train.front_gap)"),
            ("unknown_simulator", ("--simulator", "bullet"), "--simulator"),
            (
                "unknown_scenario",
                ("--scenario", "nope", "--total-steps", "8"),
                "unknown scenario 'nope'",
            ),
            ("boolean_flag_given_a_value", ("--norm-reward", "yes"), "unrecognized arguments: yes"),
            ("config_not_found", ("--config", "{tmp}/none.toml"), "file not found"),
            ("config_is_a_directory", ("--config", "{tmp}"), "cannot read it"),
        )
    ),
    CliCase(
        "train_override_without_resume",
        (*TRAIN_OUT, "--override", "--total-steps", "8"),
        "--override applies to --resume DIR only",
    ),
    CliCase("train_resume_a_file", ("train", "--resume", "{file}"), "--resume"),
    CliCase(
        "train_resume_changing_gamma",
        ("train", "--resume", "{run}", "--gamma", "0.5", "--total-steps", "24"),
        "these settings differ from it: gamma",
    ),
    CliCase(
        "train_resume_zero_torch_threads",
        ("train", "--resume", "{run}", "--torch-threads", "0"),
        "train.torch_threads",
    ),
    CliCase(
        "train_resume_of_another_algo_with_override",
        ("train", "--resume", "{run}", "--override", "--algo", "rppo", "--total-steps", "24"),
        "checkpoint is for algo 'ppo'",
    ),
    CliCase(
        "train_out_under_a_file", ("train", "--out", "{file}/r", "--total-steps", "8"), "is a file"
    ),
    # adversary train / evaluate
    *(
        CliCase(f"adversary_train_{name}", (*ADVERSARY_TRAIN, *flags), names)
        for name, flags, names in (
            ("nan_learning_rate", ("--learning-rate", "nan"), "--learning-rate (adversary."),
            ("zero_hidden", ("--hidden", "0"), "--hidden"),
            ("huge_hidden", ("--hidden", "100000"), "must be in [1, 4096]"),
            ("hdvs_not_integers", ("--hdvs", "a,b"), "expected integers like 0,1"),
            ("negative_hdv", ("--hdvs=-1",), "adversary.hdvs[0]"),
            ("hdv_beyond_the_scenario", ("--hdvs", "99"), "has HDVs 0..2, got 99"),
            ("no_hdvs", ("--hdvs", ","), "distinct HDV indices"),
            ("unknown_shield", ("--shield", "maybe"), "--shield (adversary.shield)"),
            ("gamma_above_one", ("--gamma", "2"), "--gamma (adversary.gamma)"),
            ("too_many_envs", ("--num-envs", "65"), "--num-envs"),
            ("zero_steps", ("--total-steps", "0"), "--total-steps (adversary.total_steps)"),
            ("config_not_found", ("--config", "{tmp}/none.toml"), "--config"),
            ("unknown_scenario", ("--scenario", "nope"), "unknown scenario 'nope'"),
            ("unknown_simulator", ("--simulator", "bullet"), "--simulator"),
            (
                "anneal_start_past_the_budget",
                ("--anneal-start", "10", "--total-steps", "5"),
                "below total_steps",
            ),
            ("override_without_resume", ("--override",), "--override applies to --resume DIR only"),
        )
    ),
    CliCase(
        "adversary_train_without_out", ("adversary", "train", "--ego", "greedy"), "needs --out"
    ),
    CliCase(
        "adversary_train_resume_missing",
        ("adversary", "train", "--resume", "{tmp}/none"),
        "not an adversary run directory",
    ),
    CliCase(
        "adversary_train_resume_a_file",
        ("adversary", "train", "--resume", "{file}"),
        "not an adversary run directory",
    ),
    CliCase(
        "adversary_train_resume_an_ego_run",
        ("adversary", "train", "--resume", "{run}"),
        "holds an ego run (marl-ribppo train), not an adversary run",
    ),
    CliCase("adversary_train_out_a_file", ("adversary", "train", "--out", "{file}"), "is a file"),
    CliCase("adversary_without_action", ("adversary",), "required: ACTION"),
    CliCase("adversary_unknown_action", ("adversary", "fight"), "invalid choice: 'fight'"),
    CliCase("adversary_evaluate_zero_episodes", (*NO_ADVERSARY, "--episodes", "0"), "--episodes"),
    CliCase("adversary_evaluate_negative_seed", (*NO_ADVERSARY, "--seed=-3"), "--seed"),
    CliCase("adversary_evaluate_no_run", NO_ADVERSARY, "not an adversary run directory"),
    CliCase("adversary_evaluate_json_is_a_directory", (*NO_ADVERSARY, "--json", "{tmp}"), "--json"),
    CliCase(
        "adversary_evaluate_json_name_too_long",
        (*NO_ADVERSARY, "--json", LONG),
        "longer than a file name may be",
    ),
    # falsify
    *(
        CliCase(f"falsify_{name}", (*FALSIFY_CUT_IN, *flags), names)
        for name, flags, names in (
            ("negative_budget", ("--budget=-5",), "--budget (campaign.budget)"),
            ("huge_budget", ("--budget", "100000000000"), "must be in [1, 10000000]"),
            ("nan_budget", ("--budget", "nan"), "invalid int value: 'nan'"),
            ("negative_seed", ("--seed=-1",), "--seed (campaign.seed)"),
            ("zero_workers", ("--workers", "0"), "--workers (campaign.workers)"),
            ("huge_workers", ("--workers", "1000"), "must be in [1, 512]"),
            ("too_many_shrink_steps", ("--shrink-steps", "61"), "--shrink-steps"),
            ("zero_progress_every", ("--progress-every", "0"), "--progress-every"),
            (
                "negative_max_counterexamples",
                ("--max-counterexamples=-1",),
                "--max-counterexamples",
            ),
            ("unknown_shield", ("--shield", "maybe"), "--shield (campaign.shield)"),
            ("unknown_front_gap", ("--front-gap", "x"), "--front-gap (campaign.front_gap)"),
            ("spec_typo", ("--spec", "no_colision"), "did you mean 'no_collision'"),
            ("sampler_typo", ("--sampler", "rnadom"), "did you mean 'random'"),
            ("unknown_backend", ("--backend", "threads"), "--backend (campaign.backend)"),
            (
                "adversary_of_another_family",
                ("--adversary", "{tmp}/none"),
                "only --family adversary",
            ),
            ("family_param_of_a_fixed_family", ("--family-param", "slots=2"), "only --family free"),
            ("ego_not_a_run", ("--ego", "{tmp}/none"), "is neither a scripted ego"),
            ("ego_a_file", ("--ego", "{file}"), "is neither a scripted ego"),
            ("ego_a_directory_without_a_run", ("--ego", "{tmp}"), "not a run directory"),
            ("unknown_scenario", ("--scenario", "nope"), "unknown scenario 'nope'"),
            (
                "address_without_ray",
                ("--address", "1.2.3.4:6379"),
                "--address: only with --backend ray",
            ),
        )
    ),
    CliCase(
        "falsify_adversary_family_without_run",
        ("falsify", "--family", "adversary", "--out", "{tmp}/c"),
        "give the adversary run with --adversary DIR",
    ),
    CliCase(
        "falsify_free_family_param_not_an_integer",
        ("falsify", "--family", "free", "--out", "{tmp}/c", "--family-param", "slots=abc"),
        "free.slots: must be an integer",
    ),
    CliCase(
        "falsify_free_family_param_typo",
        ("falsify", "--family", "free", "--out", "{tmp}/c", "--family-param", "slotz=2"),
        "did you mean 'slots'",
    ),
    CliCase(
        "falsify_cem_population_zero",
        (*FALSIFY_CUT_IN, "--sampler", "cem", "--sampler-param", "population=0"),
        "sampler_params.population",
    ),
    CliCase(
        "falsify_cem_nan_smoothing",
        (*FALSIFY_CUT_IN, "--sampler", "cem", "--sampler-param", "smoothing=nan"),
        "sampler_params.smoothing: must be a finite number",
    ),
    CliCase("falsify_without_family", ("falsify", "--out", "{tmp}/c"), "required: --family"),
    CliCase("falsify_without_out", ("falsify", "--family", "cut_in"), "required: --out"),
    # replay
    CliCase("replay_without_file", ("replay",), "required: file"),
    CliCase(
        "replay_gif_name_too_long",
        ("replay", "{cx}", "--gif", LONG + ".gif"),
        "longer than a file name may be",
    ),
    CliCase("replay_gif_over_its_input", ("replay", "{cx}", "--gif", "{cx}"), "end in .gif"),
    CliCase("replay_a_directory", ("replay", "{tmp}"), "cannot read counterexample file"),
    # matrix
    CliCase(
        "matrix_zero_episodes", ("matrix", "--egos", "greedy", "--episodes", "0"), "--episodes"
    ),
    CliCase(
        "matrix_huge_episodes",
        ("matrix", "--egos", "greedy", "--episodes", "1000000"),
        "must be in [1, 100000]",
    ),
    CliCase("matrix_negative_seed", ("matrix", "--egos", "greedy", "--seed=-1"), "--seed"),
    CliCase("matrix_zero_workers", ("matrix", "--egos", "greedy", "--workers", "0"), "--workers"),
    CliCase(
        "matrix_workers_a_word", ("matrix", "--egos", "greedy", "--workers", "two"), "--workers"
    ),
    CliCase("matrix_without_egos", ("matrix", "--opponents", "idm"), "--egos: give one or more"),
    CliCase(
        "matrix_opponent_typo",
        ("matrix", "--egos", "greedy", "--opponents", "cutin"),
        "did you mean 'cut_in'",
    ),
    CliCase(
        "matrix_opponent_adversary_empty",
        ("matrix", "--egos", "greedy", "--opponents", "adversary:"),
        "give an adversary run directory",
    ),
    CliCase(
        "matrix_opponent_adversary_missing",
        ("matrix", "--egos", "greedy", "--opponents", "adversary:{tmp}/none"),
        "not found",
    ),
    CliCase(
        "matrix_ego_not_a_run", ("matrix", "--egos", "{tmp}/none"), "is neither a scripted ego"
    ),
    CliCase("matrix_ego_typo", ("matrix", "--egos", "gredy"), "'gredy' is neither a scripted ego"),
    CliCase(
        "matrix_from_json_missing", ("matrix", "--from-json", "{tmp}/none.json"), "--from-json"
    ),
    CliCase(
        "matrix_from_json_with_egos",
        ("matrix", "--from-json", "{cx}", "--egos", "greedy"),
        "give it without --egos and --simulator",
    ),
    CliCase(
        "matrix_from_json_not_a_matrix",
        ("matrix", "--from-json", "{cx}"),
        "is not a matrix written by --json",
    ),
    CliCase(
        "matrix_json_over_its_from_json",
        ("matrix", "--from-json", "{cx}", "--json", "{cx}"),
        "given with --from-json, which this command reads",
    ),
    CliCase(
        "matrix_json_and_heatmap_one_file",
        (*MATRIX_IDM, "--json", "{tmp}/x.png", "--out", "{tmp}/x.png"),
        "is also the --json output",
    ),
    CliCase("matrix_json_is_a_directory", (*MATRIX_IDM, "--json", "{tmp}"), "is a directory"),
    CliCase("matrix_json_under_a_file", (*MATRIX_IDM, "--json", "{file}/m.json"), "is a file"),
    CliCase("matrix_heatmap_under_a_file", (*MATRIX_IDM, "--out", "{file}/m.png"), "is a file"),
    CliCase("matrix_unknown_simulator", (*MATRIX_IDM, "--simulator", "bullet"), "--simulator"),
    CliCase(
        "matrix_json_over_its_egos_checkpoint",
        (*MATRIX_OF_THE_RUN, "--json", "{run}/checkpoint.pt"),
        "checkpoint.pt lies inside the ego run",
    ),
    # robust-train
    *(
        CliCase(f"robust_train_{name}", (*ROBUST, *flags), names)
        for name, flags, names in (
            ("zero_rounds", ("--rounds", "0"), "--rounds (robust.rounds)"),
            ("too_many_rounds", ("--rounds", "1000"), "must be in [1, 100]"),
            ("zero_steps_per_round", ("--steps-per-round", "0"), "--steps-per-round"),
            ("zero_campaign_budget", ("--campaign-budget", "0"), "--campaign-budget"),
            ("zero_eval_episodes", ("--eval-episodes", "0"), "--eval-episodes"),
            ("zero_workers", ("--workers", "0"), "--workers (robust.workers)"),
            ("negative_seed", ("--seed=-1",), "--seed (robust.seed)"),
            ("nan_adversary_steps", ("--adversary-steps", "nan"), "--adversary-steps"),
            ("sb3_algo", ("--algo", "dqn"), "got 'dqn'"),
            ("algo_typo", ("--algo", "ribpo-s"), "got 'ribpo-s'"),
            ("adversary_hdvs_not_integers", ("--adversary-hdvs", "x"), "--adversary-hdvs"),
            ("adversary_hdv_beyond_the_scene", ("--adversary-hdvs", "99"), "which has 3 HDVs"),
            ("family_typo", ("--campaign-family", "cutin"), "did you mean 'cut_in'"),
            ("unknown_sampler", ("--campaign-sampler", "zzz"), "unknown sampler 'zzz'"),
            ("unknown_adversary_scenario", ("--adversary-scenario", "nope"), "unknown scenario"),
            ("init_not_a_run", ("--init", "{tmp}/none"), "holds no trained run"),
            ("init_a_file", ("--init", "{file}"), "holds no trained run"),
            ("unknown_backend", ("--backend", "threads"), "--backend (robust.backend)"),
            ("address_without_ray", ("--address", "x:1"), "only with backend ray"),
            ("config_not_found", ("--config", "{tmp}/none.toml"), "file not found"),
        )
    ),
    CliCase("robust_train_out_a_file", ("robust-train", "--out", "{file}"), "is a file"),
    CliCase("robust_train_without_out", ("robust-train",), "required: --out"),
    # experiment
    CliCase(
        "experiment_spec_not_found",
        ("experiment", "{tmp}/none.toml", "--out", "{tmp}/s"),
        "no such spec file or shipped spec",
    ),
    CliCase(
        "experiment_shipped_spec_typo",
        ("experiment", "papr", "--out", "{tmp}/s"),
        "did you mean 'paper'",
    ),
    CliCase(
        "experiment_zero_workers",
        ("experiment", "paper", "--out", "{tmp}/s", "--workers", "0"),
        "--workers",
    ),
    CliCase(
        "experiment_unknown_backend",
        ("experiment", "paper", "--out", "{tmp}/s", "--backend", "threads"),
        "--backend: 'threads'",
    ),
    CliCase(
        "experiment_address_without_ray",
        ("experiment", "paper", "--out", "{tmp}/s", "--address", "x:1"),
        "--address: only with --backend ray",
    ),
    CliCase("experiment_out_a_file", ("experiment", "paper", "--out", "{file}"), "is a file"),
    CliCase("experiment_without_out", ("experiment", "paper"), "required: --out"),
    CliCase(
        "experiment_out_name_too_long",
        ("experiment", "paper", "--out", LONG),
        "longer than a file name may be",
    ),
    CliCase(
        "experiment_report_only_of_nothing",
        ("experiment", "paper", "--out", "{tmp}/s", "--report-only"),
        "holds no study (study.json missing)",
    ),
    # plot
    CliCase("plot_unknown_figure", ("plot", "heatmap"), "invalid choice: 'heatmap'"),
    CliCase(
        "plot_figure_not_an_image",
        ("plot", "risk-field", "--out", "{tmp}/o.txt"),
        "does not end in .png",
    ),
    CliCase(
        "plot_figure_name_too_long",
        ("plot", "risk-field", "--out", LONG + ".png"),
        "longer than a file name may be",
    ),
    CliCase(
        "plot_shield_with_runs",
        ("plot", "shield", "{tmp}", "--out", "{tmp}/o.png"),
        "takes no run directories",
    ),
    CliCase(
        "plot_curves_of_no_run",
        ("plot", "curves", "{tmp}/none", "--out", "{tmp}/o.png"),
        "not a run directory",
    ),
    CliCase(
        "plot_curves_of_a_file",
        ("plot", "curves", "{file}", "--out", "{tmp}/o.png"),
        "not a run directory",
    ),
    CliCase(
        "plot_rollout_not_for_risk_field",
        ("plot", "risk-field", "--rollout", "{run}"),
        "for 'plot study' only",
    ),
    CliCase(
        "plot_study_of_two_directories",
        ("plot", "study", "{tmp}", "{run}"),
        "needs one study directory",
    ),
    CliCase("plot_study_of_a_file", ("plot", "study", "{file}"), "needs one study directory"),
    CliCase(
        "plot_study_out_a_file",
        ("plot", "study", "{tmp}", "--out", "{file}"),
        "is a file, not a directory",
    ),
    CliCase(
        "plot_study_rollout_not_a_run",
        ("plot", "study", "{tmp}", "--rollout", "{tmp}/none"),
        "--rollout",
    ),
    CliCase(
        "plot_study_negative_example_seeds",
        ("plot", "study", "{tmp}", "--example-seeds=-3"),
        "got -3",
    ),
    CliCase(
        "plot_study_example_seeds_a_word",
        ("plot", "study", "{tmp}", "--example-seeds", "many"),
        "--example-seeds",
    ),
    CliCase("plot_study_without_results", ("plot", "study", "{tmp}"), "no results.json"),
    # bench
    CliCase("bench_negative_steps", ("bench", "env", "--steps=-1"), "--steps must be >= 1"),
    CliCase("bench_nan_steps", ("bench", "env", "--steps", "nan"), "--steps"),
    CliCase("bench_zero_repeats", ("bench", "env", "--repeats", "0"), "--repeats"),
    CliCase(
        "bench_shield_with_a_scenario",
        ("bench", "shield", "--scenario", "normal"),
        "'bench shield' does not read it",
    ),
    CliCase(
        "bench_mpc_with_repeats", ("bench", "mpc", "--repeats", "2"), "'bench mpc' does not read it"
    ),
    CliCase(
        "bench_falsify_with_steps",
        ("bench", "falsify", "--steps", "5"),
        "'bench falsify' does not read it",
    ),
    CliCase(
        "bench_env_with_families",
        ("bench", "env", "--families", "cut_in"),
        "'bench env' does not read it",
    ),
    CliCase(
        "bench_falsify_family_typo",
        ("bench", "falsify", "--families", "cutin"),
        "did you mean 'cut_in'",
    ),
    CliCase("bench_falsify_no_families", ("bench", "falsify", "--families", ","), "--families"),
    CliCase("bench_unknown_target", ("bench", "gpu"), "invalid choice: 'gpu'"),
    CliCase("bench_without_target", ("bench",), "required: target"),
    CliCase("bench_json_is_a_directory", ("bench", "env", "--json", "{tmp}"), "is a directory"),
    CliCase("bench_json_under_a_file", ("bench", "env", "--json", "{file}/b.json"), "is a file"),
    CliCase(
        "bench_unknown_scenario",
        ("bench", "env", "--scenario", "nope", "--steps", "1", "--repeats", "1"),
        "unknown scenario 'nope'",
    ),
    # render-obs
    CliCase("render_obs_negative_seed", ("render-obs", "--seed=-1"), "--seed"),
    CliCase("render_obs_out_is_a_directory", ("render-obs", "--out", "{tmp}"), "is a directory"),
    CliCase("render_obs_out_under_a_file", ("render-obs", "--out", "{file}/o.png"), "is a file"),
    CliCase("render_obs_unknown_observation", ("render-obs", "--observation", "lidar"), "'lidar'"),
    CliCase("render_obs_step_a_word", ("render-obs", "--step", "abc"), "--step"),
    CliCase(
        "render_obs_step_past_the_episode",
        ("render-obs", "--step", "100000"),
        "the episode ended before --step 100000",
    ),
    CliCase(
        "render_obs_unknown_scenario",
        ("render-obs", "--scenario", "nope"),
        "unknown scenario 'nope'",
    ),
    # run
    CliCase("run_zero_episodes", ("run", "--episodes", "0", "--out", "{tmp}/m"), "--episodes"),
    CliCase("run_negative_seed", ("run", "--seed=-1", "--out", "{tmp}/m"), "--seed"),
    CliCase(
        "run_algo_typo",
        ("run", "--algo", "ppoo", "--total-steps", "8", "--out", "{tmp}/m"),
        "did you mean 'ppo'",
    ),
    CliCase("run_out_a_file", ("run", "--total-steps", "8", "--out", "{file}"), "is a file"),
    CliCase("run_steps_a_word", ("run", "--total-steps", "abc"), "--total-steps"),
    CliCase(
        "run_out_name_too_long",
        ("run", "--total-steps", "8", "--out", LONG),
        "longer than a file name may be",
    ),
    # scenarios and the top level
    CliCase("scenarios_unknown_action", ("scenarios", "check"), "invalid choice: 'check'"),
    CliCase(
        "scenarios_validate_missing_file",
        ("scenarios", "validate", "{tmp}/none.toml"),
        "scenario file not found",
        code=1,
    ),
    CliCase("unknown_command", ("fly",), "invalid choice: 'fly'"),
    CliCase("no_command", (), "required: COMMAND"),
]


# --------------------------------------------------------------------------- checkpoints


@dataclass(frozen=True)
class CheckpointCase:
    """A run directory whose checkpoint is broken by ``damage``; ``command`` (``{run}``
    filled in) must exit 2 naming ``names`` and leave the run exactly as it was."""

    id: str
    damage: Callable[[Path], None]
    command: tuple[str, ...]
    names: str


def _edit_checkpoint(edit: Callable[[dict[str, Any]], Any]) -> Callable[[Path], None]:
    def damage(run: Path) -> None:
        import torch

        path = run / "checkpoint.pt"
        data = torch.load(path, map_location="cpu", weights_only=True)
        replaced = edit(data)
        torch.save(data if replaced is None else replaced, path)

    return damage


def _nan_weights(data: dict[str, Any]) -> None:
    first = next(iter(data["model"]))
    data["model"][first] = data["model"][first].clone().fill_(float("nan"))


def _inf_optimizer(data: dict[str, Any]) -> None:
    for state in data["optimizer"]["state"].values():
        state["exp_avg"] = state["exp_avg"].clone().fill_(float("inf"))
        break


def _wrong_shape(data: dict[str, Any]) -> None:
    first = next(iter(data["model"]))
    data["model"][first] = data["model"][first][..., :1].clone()


def _drop_model(data: dict[str, Any]) -> None:
    del data["model"]


def _truncate(run: Path) -> None:
    path = run / "checkpoint.pt"
    path.write_bytes(path.read_bytes()[:100])


def _remove(run: Path) -> None:
    (run / "checkpoint.pt").unlink()


RESUME = ("train", "--resume", "{run}", "--total-steps", "64")
EVALUATE = ("evaluate", "{run}", "--episodes", "1")
CHECKPOINT_CASES = [
    CheckpointCase("nan_weights_evaluate", _edit_checkpoint(_nan_weights), EVALUATE, "NaN"),
    CheckpointCase("nan_weights_resume", _edit_checkpoint(_nan_weights), RESUME, "NaN"),
    CheckpointCase("inf_optimizer_resume", _edit_checkpoint(_inf_optimizer), RESUME, "optimizer"),
    CheckpointCase("truncated_evaluate", _truncate, EVALUATE, "corrupt or unreadable"),
    CheckpointCase("truncated_resume", _truncate, RESUME, "corrupt or unreadable"),
    CheckpointCase("missing_evaluate", _remove, EVALUATE, "no checkpoint"),
    CheckpointCase(
        "foreign_algo_resume",
        _edit_checkpoint(lambda d: d.update(algo="rppo")),
        RESUME,
        "checkpoint is for algo 'rppo'",
    ),
    CheckpointCase(
        "not_a_dict",
        _edit_checkpoint(lambda d: [1, 2, 3]),
        EVALUATE,
        "not a marl-ribppo checkpoint",
    ),
    CheckpointCase("missing_keys", _edit_checkpoint(_drop_model), EVALUATE, "missing model"),
    CheckpointCase(
        "future_format",
        _edit_checkpoint(lambda d: d.update(format_version=99)),
        EVALUATE,
        "checkpoint format 99",
    ),
    CheckpointCase(
        "weights_of_another_shape",
        _edit_checkpoint(_wrong_shape),
        EVALUATE,
        "weights do not match",
    ),
    CheckpointCase(
        "weights_of_another_shape_resume",
        _edit_checkpoint(_wrong_shape),
        RESUME,
        "weights do not match",
    ),
    CheckpointCase(
        "step_counter_a_string",
        _edit_checkpoint(lambda d: d.update(global_step="abc")),
        EVALUATE,
        "global_step",
    ),
    CheckpointCase(
        "step_counter_a_string_resume",
        _edit_checkpoint(lambda d: d.update(global_step="abc")),
        RESUME,
        "global_step",
    ),
    CheckpointCase(
        "negative_step_counter",
        _edit_checkpoint(lambda d: d.update(global_step=-5)),
        RESUME,
        "global_step",
    ),
    CheckpointCase(
        "model_not_a_state_dict",
        _edit_checkpoint(lambda d: d.update(model="x")),
        EVALUATE,
        "model",
    ),
    CheckpointCase(
        "model_not_a_state_dict_resume",
        _edit_checkpoint(lambda d: d.update(model="x")),
        RESUME,
        "model",
    ),
    CheckpointCase(
        "obs_shape_of_strings",
        _edit_checkpoint(lambda d: d.update(obs_shape=["a"])),
        EVALUATE,
        "obs_shape",
    ),
    CheckpointCase(
        "obs_shape_of_another_size",
        _edit_checkpoint(lambda d: d.update(obs_shape=[3, 7])),
        EVALUATE,
        "weights do not match",
    ),
    CheckpointCase(
        "resume_below_the_steps_done",
        lambda run: None,
        ("train", "--resume", "{run}", "--total-steps", "1"),
        "--total-steps",
    ),
]


# --------------------------------------------------------------------------- replay files


@dataclass(frozen=True)
class ReplayCase:
    """A counterexample file edited by ``edit`` (the checksum recomputed when ``reseal``);
    ``replay`` must exit 2 naming ``names``."""

    id: str
    edit: Callable[[dict[str, Any]], Any]
    names: str
    reseal: bool = True


def _set(key: str, value: Any) -> Callable[[dict[str, Any]], None]:
    return lambda d: d.update({key: value})


def _shift_parameter(d: dict[str, Any]) -> None:
    name = next(iter(d["parameters"]))
    d["parameters"][name] = float(d["parameters"][name]) * 0.9


def _adversary_to_idm(d: dict[str, Any]) -> None:
    table = d["scenario"]["hdv"][d["adversaries"][0]]
    table["policy"], table["params"] = "idm", {}


REPLAY_CASES = [
    ReplayCase("adversaries_string", _set("adversaries", "abc"), "adversaries"),
    ReplayCase("adversaries_null", _set("adversaries", None), "adversaries"),
    ReplayCase("robustness_string", _set("robustness", "bad"), "robustness"),
    ReplayCase("negative_seed", _set("seed", -1), "seed"),
    ReplayCase("edited_parameters", _shift_parameter, "parameters"),
    ReplayCase("edited_adversaries", _set("adversaries", [2]), "adversaries"),
    ReplayCase("adversary_not_the_family_policy", _adversary_to_idm, "adversaries"),
    ReplayCase("tampered", _set("robustness", -5.0), "checksum", reseal=False),
    ReplayCase("unknown_family", _set("family", "zigzag"), "family"),
    ReplayCase("wrong_format", _set("format", "other/9"), "format"),
    ReplayCase("shield_maybe", _set("shield", "maybe"), "shield"),
    ReplayCase("scenario_not_a_table", _set("scenario", [1, 2]), "scenario"),
    ReplayCase("missing_fields", lambda d: d.pop("trace_hash"), "missing trace_hash"),
    ReplayCase("both_point_and_commands", _set("commands", [[0.0, 0.0]]), "exactly one"),
]


def edited_counterexample(original: dict[str, Any], case: ReplayCase) -> dict[str, Any]:
    from verification.replay import checksum

    data = copy.deepcopy(original)
    case.edit(data)
    if case.reseal:
        data["checksum"] = checksum(data)
    return data


# --------------------------------------------------------------------------- directories


@dataclass(frozen=True)
class DirectoryCase:
    """A directory prepared by ``prepare(tmp) -> argv`` on which the command exits 2
    naming ``names``, changing nothing."""

    id: str
    prepare: Callable[[Path, dict[str, Path]], tuple[str, ...]]
    names: str


FALSIFY = ("falsify", "--family", "cut_in", "--budget", "4", "--shield", "off")
FALSIFY += ("--max-counterexamples", "0")


def _campaign_copy(tmp: Path, fixtures: dict[str, Path]) -> Path:
    import shutil

    out = tmp / "campaign"
    shutil.copytree(fixtures["campaign"], out)
    return out


def _other_campaign(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    return (*FALSIFY[:3], "--budget", "4", "--shield", "on", "--out", str(out))  # not "off"


def _no_campaign_file(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    (out / "campaign.json").unlink()
    return (*FALSIFY, "--out", str(out))


def _malformed_campaign_file(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    (out / "campaign.json").write_text("{not json")
    return (*FALSIFY, "--out", str(out))


def _malformed_record(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    lines = (out / "evaluations.jsonl").read_text().splitlines(keepends=True)
    lines[0] = "garbage\n"
    (out / "evaluations.jsonl").write_text("".join(lines))
    return (*FALSIFY, "--out", str(out))


def _edited_record(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    first["point"] = {k: float(v) * 0.5 + 1.0 for k, v in first["point"].items()}
    lines[0] = json.dumps(first)
    (out / "evaluations.jsonl").write_text("\n".join(lines) + "\n")
    return (*FALSIFY, "--out", str(out))


def _run_copy(tmp: Path, fx: dict[str, Path]) -> Path:
    import shutil

    run = tmp / "run"
    shutil.copytree(fx["run"], run)
    return run


def _train_over_a_run(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    return ("train", "--algo", "ppo", "--total-steps", "8", "--out", str(run))


def _resume_without_config(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    (run / "config.toml").unlink()
    return ("train", "--resume", str(run))


def _resume_changed_algo(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    return ("train", "--resume", str(run), "--algo", "rppo")


def _resume_malformed_config(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    (run / "config.toml").write_text("algo = [\n")
    return ("train", "--resume", str(run))


def _evaluate_not_a_run(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    (tmp / "empty").mkdir()
    return ("evaluate", str(tmp / "empty"))


def _campaign_under_a_file(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    (tmp / "f").write_text("x")
    return (*FALSIFY, "--out", str(tmp / "f" / "c"))


def _resume_unknown_setting(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    text = (run / "config.toml").read_text() + "colour = 3\n"
    (run / "config.toml").write_text(text)
    return ("train", "--resume", str(run))


def _campaign_record_of_other_index(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    lines = (out / "evaluations.jsonl").read_text().splitlines()
    first = json.loads(lines[0])
    first["robustness"] = "low"
    lines[0] = json.dumps(first)
    (out / "evaluations.jsonl").write_text("\n".join(lines) + "\n")
    return (*FALSIFY, "--out", str(out))


def _plot_a_run_that_logged_nothing(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    (run / "metrics.csv").write_text("step,key,value\n")  # killed before its first row
    return ("plot", "curves", str(run), "--out", str(tmp / "curves.png"))


DIRECTORY_CASES = [
    DirectoryCase("campaign_of_other_settings", _other_campaign, "holds a different campaign"),
    DirectoryCase("campaign_without_its_file", _no_campaign_file, "campaign.json"),
    DirectoryCase("malformed_campaign_file", _malformed_campaign_file, "malformed campaign file"),
    DirectoryCase("malformed_record_line", _malformed_record, "malformed evaluation record"),
    DirectoryCase("record_of_another_campaign", _edited_record, "does not match"),
    DirectoryCase("record_with_bad_robustness", _campaign_record_of_other_index, "malformed"),
    DirectoryCase("train_over_a_trained_run", _train_over_a_run, "already holds a trained run"),
    DirectoryCase("resume_without_config", _resume_without_config, "not a run directory"),
    DirectoryCase("resume_with_another_algo", _resume_changed_algo, "algo"),
    DirectoryCase("resume_malformed_config", _resume_malformed_config, "malformed TOML"),
    DirectoryCase("resume_unknown_setting", _resume_unknown_setting, "colour"),
    DirectoryCase("evaluate_a_directory_without_a_run", _evaluate_not_a_run, "not a run directory"),
    DirectoryCase("campaign_under_a_file", _campaign_under_a_file, "is a file"),
    DirectoryCase("plot_a_run_that_logged_nothing", _plot_a_run_that_logged_nothing, "no rows"),
]


def _resume_after_the_checkpoint_was_removed(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    (run / "checkpoint.pt").unlink()  # metrics.csv still logs the training
    return ("train", "--resume", str(run), "--total-steps", "24")


DIRECTORY_CASES += [
    DirectoryCase(
        "resume_after_the_checkpoint_was_removed",
        _resume_after_the_checkpoint_was_removed,
        "checkpoint.pt is missing, though metrics.csv logs training to step 16, past the "
        "first checkpoint (step 16)",
    ),
]

# Outputs into directories of another kind, or into what the command reads; flags that a
# resume cannot take.
CLI_CASES += [
    CliCase(
        "resume_with_out",
        ("train", "--resume", "{run}", "--out", "{tmp}/x", "--total-steps", "24"),
        "--out: not with --resume",
    ),
    CliCase(
        "resume_with_config",
        ("train", "--resume", "{run}", "--config", "{tmp}/c.toml", "--total-steps", "24"),
        "--config: not with --resume",
    ),
    CliCase(
        "adversary_resume_with_out",
        ("adversary", "train", "--resume", "{run}", "--out", "{tmp}/x"),
        "--out: not with --resume",
    ),
    CliCase(
        "falsify_out_is_an_ego_run",
        ("falsify", "--family", "cut_in", "--budget", "1", "--out", "{run}"),
        "holds an ego run (marl-ribppo train), not a campaign",
    ),
    CliCase(
        "falsify_out_is_the_ego_it_reads",
        ("falsify", "--family", "cut_in", "--budget", "1", "--ego", "{run}", "--out", "{run}"),
        "holds an ego run (marl-ribppo train), not a campaign",
    ),
    CliCase(
        "falsify_out_inside_the_ego_it_reads",
        ("falsify", "--family", "cut_in", "--budget", "1", "--ego", "{run}", "--out", "{run}/c"),
        "lies inside the ego run",
    ),
    CliCase(
        "experiment_out_is_an_ego_run",
        ("experiment", "paper", "--out", "{run}"),
        "holds an ego run (marl-ribppo train), not a study",
    ),
    CliCase(
        "robust_train_out_is_an_ego_run",
        ("robust-train", "--out", "{run}"),
        "holds an ego run (marl-ribppo train), not a robust-training run",
    ),
    CliCase(
        "robust_train_out_is_a_campaign",
        ("robust-train", "--out", "{campaign}"),
        "holds a campaign (marl-ribppo falsify), not a robust-training run",
    ),
    CliCase(
        "train_out_is_a_campaign",
        ("train", "--algo", "ppo", "--total-steps", "8", "--out", "{campaign}"),
        "holds a campaign (marl-ribppo falsify), not an ego run",
    ),
    CliCase("render_obs_out_not_a_figure", ("render-obs", "--out", "{tmp}/o.txt"), "--out"),
    CliCase(
        "main_job_unknown_scenario",
        ("run", "--scenario", "nope", "--total-steps", "8", "--out", "{tmp}/m"),
        "unknown scenario 'nope'",
    ),
    CliCase(
        "validate_a_directory",
        ("scenarios", "validate", "{tmp}"),
        "is a directory, not a scenario file",
        code=1,
    ),
    CliCase(
        "train_config_not_found",
        ("train", "--config", "{tmp}/none.toml", "--out", "{tmp}/r"),
        "--config: ",
    ),
    CliCase(
        "matrix_ego_twice",
        ("matrix", "--egos", "greedy", "greedy", "--opponents", "idm", "--episodes", "1"),
        "--egos: 'greedy' is given twice",
    ),
    CliCase(
        "matrix_opponent_twice",
        ("matrix", "--egos", "greedy", "--opponents", "idm,idm", "--episodes", "1"),
        "--opponents: 'idm' is given twice",
    ),
]


RUN_READERS = {
    "evaluate": ("evaluate", "{run}", "--episodes", "1"),
    "resume": ("train", "--resume", "{run}", "--total-steps", "24"),
    "matrix": ("matrix", "--egos", "{run}", "--opponents", "idm", "--episodes", "1"),
    "adversary_ego": ("adversary", "train", "--ego", "{run}", "--out", "{tmp}/a"),
    "falsify_ego": (*FALSIFY_CUT_IN, "--ego", "{run}", "--budget", "1"),
}
"""Commands that read an ego run directory ({run}), each stopped by its damage."""


def _damaged_run(
    damage: Callable[[Path], None], argv: tuple[str, ...]
) -> Callable[[Path, dict[str, Path]], tuple[str, ...]]:
    def prepare(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
        run = _run_copy(tmp, fx)
        damage(run)
        return tuple(a.format(run=run, tmp=tmp) for a in argv)

    return prepare


def _edit_config(run: Path, pattern: str, replacement: str) -> None:
    import re

    path = run / "config.toml"
    text, count = re.subn(pattern, replacement, path.read_text(), flags=re.M)
    assert count == 1, (pattern, text)
    path.write_text(text)


def _config_of_a_newer_format(run: Path) -> None:
    _edit_config(run, r"^format_version = \d+$", "format_version = 99")


def _config_out_of_range(run: Path) -> None:
    _edit_config(run, r"^gamma = .*$", "gamma = 7.0")


def _config_not_utf8(run: Path) -> None:
    path = run / "config.toml"
    path.write_bytes(path.read_bytes() + b"\n# \xff\n")


DIRECTORY_CASES += (
    [
        DirectoryCase(f"{damage.__name__.strip('_')}_{command}", _damaged_run(damage, argv), names)
        for damage, names in (
            (_config_of_a_newer_format, "ego run format version 99, newer than the 2"),
            (_config_out_of_range, "config.toml: gamma: must be in [0.0, 1.0], got 7.0"),
        )
        for command, argv in RUN_READERS.items()
    ]
    + [
        DirectoryCase(
            f"missing_checkpoint_{command}",
            _damaged_run(_remove, argv),
            "no checkpoint (was the run started?",
        )
        for command, argv in RUN_READERS.items()
        # evaluate: CHECKPOINT_CASES' missing_evaluate; resume: no checkpoint yet starts at 0
        if command not in ("evaluate", "resume")
    ]
    + [
        DirectoryCase(
            "config_not_utf8_evaluate",
            _damaged_run(_config_not_utf8, RUN_READERS["evaluate"]),
            "not UTF-8 text",
        ),
        DirectoryCase(
            "empty_config_evaluate",
            _damaged_run(lambda run: (run / "config.toml").write_text(""), RUN_READERS["evaluate"]),
            "checkpoint is for algo 'ppo', the run is 'ribppo-s'",
        ),
    ]
)


# --------------------------------------------------------------------------- files


@dataclass(frozen=True)
class Link:
    """A symbolic link to ``target`` (``{tmp}`` filled in; ``{self}``: itself, a loop)."""

    target: str


DIR = object()
"""A `FileCase` entry that is an (empty) directory."""


@dataclass(frozen=True)
class FileCase:
    """Files written into the working directory first (``files``: name -> text, bytes, a
    `Link` or `DIR`), then ``argv`` (``{tmp}``... filled in) exits ``code`` naming
    ``names``, changing nothing."""

    id: str
    files: tuple[tuple[str, Any], ...]
    argv: tuple[str, ...]
    names: str
    code: int = 2


def make_files(case: FileCase, tmp: Path) -> None:
    import os

    for name, content in case.files:
        path = tmp / name
        if content is DIR:
            path.mkdir()
        elif isinstance(content, Link):
            target = content.target.format(tmp=tmp, self=path)
            os.symlink(target, path)
        elif isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content)


def _config_cases(
    prefix: str, argv: tuple[str, ...], cases: tuple[tuple[str, Any, str], ...]
) -> list[FileCase]:
    return [
        FileCase(
            f"{prefix}_{name}", (("c.toml", text),), (*argv, "--config", "{tmp}/c.toml"), names
        )
        for name, text, names in cases
    ]


SPEC = ("experiment", "{tmp}/s.toml", "--out", "{tmp}/study")
DANGLING = Link("{tmp}/nowhere/target")
LOOP = Link("{self}")
FILE_CASES = [
    # --config files of train, adversary train and robust-train
    *_config_cases(
        "train_config",
        TRAIN_OUT,
        (
            ("unknown_key", "learnig_rate = 0.1\n", "did you mean 'learning_rate'"),
            ("wrong_type", 'num_envs = "two"\n', "num_envs: must be an integer"),
            ("out_of_range", "gamma = 1.5\n", "gamma: must be in [0.0, 1.0], got 1.5"),
            ("nan", "learning_rate = nan\n", "learning_rate: must be a finite number"),
            ("a_table_for_a_number", "[gamma]\nx = 1\n", "gamma: must be a number"),
            ("not_utf8", b'algo = "ppo\xff"\n', "not UTF-8 text (byte 11)"),
            ("malformed", "algo = \n", "malformed TOML"),
            ("newer_format", "format_version = 99\n", "format version 99, newer than"),
            ("algo_typo", 'algo = "ribpo-s"\n', "did you mean 'ribppo-s'"),
        ),
    ),
    *_config_cases(
        "adversary_config",
        ADVERSARY_TRAIN,
        (
            ("unknown_key", "hiden = 4\n", "did you mean 'hidden'"),
            ("wrong_type", 'hdvs = "0"\n', "adversary.hdvs: must be a list"),
            ("not_utf8", b"\x80\n", "--config"),
            (
                "unknown_reward_key",
                "[reward]\nbonus = 1.0\n",
                "adversary.reward.bonus: unknown key",
            ),
        ),
    ),
    *_config_cases(
        "robust_config",
        ROBUST,
        (
            ("unknown_key", "roundz = 2\n", "did you mean 'rounds'"),
            ("wrong_type", 'rounds = "two"\n', "robust.rounds: must be an integer"),
            ("out_of_range", "rounds = 101\n", "robust.rounds: must be in [1, 100]"),
            ("not_utf8", b"\xc3\x28 = 1\n", "not UTF-8 text (byte 0)"),
            ("unknown_mixture_kind", "[mixture]\ngods = 1.0\n", "robust.mixture.gods"),
            (
                "all_zero_mixture",
                "[mixture]\nidm = 0.0\nfamilies = 0.0\nadversaries = 0.0\ncounterexamples = 0.0\n",
                "not all 0",
            ),
            (
                "train_sets_the_seed",
                "[train]\nseed = 1\n",
                "robust.train.seed: set by robust-train",
            ),
            (
                "train_value_out_of_range",
                "[train]\nlearning_rate = -1.0\n",
                "robust.train.learning_rate",
            ),
            (
                "adversary_train_out_of_range",
                "[adversary_train]\nhidden = 0\n",
                "robust.adversary_train.hidden",
            ),
            ("scene_out_of_range", "[scene]\nlane_count = 99\n", "robust.scene"),
        ),
    ),
    # experiment spec files
    *(
        FileCase(f"experiment_spec_{name}", (("s.toml", text),), SPEC, names)
        for name, text, names in (
            ("unknown_key", "total_stpes = 8\n", "did you mean 'total_steps'"),
            ("algorithms_not_a_list", 'algorithms = "ppo"\n', "spec.algorithms: must be a list"),
            ("algorithm_typo", 'algorithms = ["ppoo"]\n', "unknown algorithm 'ppoo'"),
            ("no_algorithms", "algorithms = []\n", "spec.algorithms: give at least one"),
            ("seed_twice", "seeds = [0, 0]\n", "spec.seeds: 0 given more than once"),
            ("negative_seed", "seeds = [-1]\n", "spec.seeds[0]: must be >= 0"),
            ("zero_steps", "total_steps = 0\n", "spec.total_steps: must be >= 1"),
            ("huge_eval_episodes", "eval_episodes = 1000000\n", "spec.eval_episodes"),
            ("not_utf8", b'name = "\xff\xfe"\n', "not UTF-8 text"),
            ("malformed", "algorithms = [\n", "malformed TOML"),
            ("scenario_typo", 'scenarios = ["nromal"]\n', "did you mean 'normal'"),
            ("scenario_file_missing", 'scenarios = ["missing.toml"]\n', "'missing.toml' not found"),
            ("train_sets_the_seed", "[train]\nseed = 3\n", "spec.train.seed: set by the study"),
            ("train_out_of_range", "[train]\ngamma = 3.0\n", "spec.train.gamma"),
            (
                "env_override_wrong_type",
                '[env_overrides]\nlane_count = "x"\n',
                "spec.env_overrides",
            ),
            ("unknown_eval_policy", 'eval_policy = "best"\n', "spec.eval_policy"),
            (
                "seeds_of_another_scenario",
                "[seeds_by_scenario]\ndense = [1]\n",
                "not one of the spec's scenarios",
            ),
            (
                "negative_seed_of_an_algorithm",
                "[seeds_by_algorithm]\nppo = [-1]\n",
                "list of seeds >= 0",
            ),
        )
    ),
    FileCase(
        "experiment_out_is_its_spec",
        (("s.toml", 'algorithms = ["ppo"]\n'),),
        ("experiment", "{tmp}/s.toml", "--out", "{tmp}/s.toml"),
        "is a file, not a directory",
    ),
    # counterexample files that are not JSON objects
    *(
        FileCase(f"replay_{name}", (("cx.json", text),), ("replay", "{tmp}/cx.json"), names)
        for name, text, names in (
            ("truncated_file", '{"format": "marl-ribppo-counterexample/1", "seed": ', "not JSON"),
            ("empty_file", "", "not JSON"),
            ("not_utf8", b'{"format": "\xff"}', "cannot read counterexample file"),
            ("a_json_string", '"cx"', "not a JSON object"),
        )
    ),
    FileCase(
        "matrix_from_json_empty",
        (("m.json", ""),),
        ("matrix", "--from-json", "{tmp}/m.json"),
        "not a matrix written by --json",
    ),
    FileCase(
        "matrix_from_json_a_list",
        (("m.json", "[1]"),),
        ("matrix", "--from-json", "{tmp}/m.json"),
        "not a matrix written by --json",
    ),
    # outputs that are symbolic links pointing nowhere or looping, or directories
    *(
        FileCase(f"{name}_{kind}", ((entry, link),), argv, f"is a symbolic link that {what}")
        for kind, link, what in (
            ("dangling", DANGLING, "points to nothing"),
            ("loop", LOOP, "loops"),
        )
        for name, entry, argv in (
            ("simulate_json", "o.json", ("simulate", "--json", "{tmp}/o.json")),
            ("train_out", "r", ("train", "--out", "{tmp}/r", "--total-steps", "8")),
            ("falsify_out", "c", (*FALSIFY_CUT_IN,)),
            ("evaluate_gif", "o.gif", ("evaluate", "{run}", "--gif", "{tmp}/o.gif")),
            ("replay_gif", "o.gif", ("replay", "{cx}", "--gif", "{tmp}/o.gif")),
            ("matrix_json", "m.json", (*MATRIX_IDM, "--json", "{tmp}/m.json")),
            ("bench_json", "b.json", ("bench", "env", "--json", "{tmp}/b.json")),
            ("adversary_train_out", "a", ADVERSARY_TRAIN),
            ("robust_train_out", "r", ROBUST),
            ("experiment_out", "s", ("experiment", "paper", "--out", "{tmp}/s")),
            ("render_obs_out", "o.png", ("render-obs", "--out", "{tmp}/o.png")),
        )
    ),
    FileCase(
        "falsify_out_under_a_dangling_link",
        (("p", DANGLING),),
        ("falsify", "--family", "cut_in", "--out", "{tmp}/p/c"),
        "p is a symbolic link that points to nothing",
    ),
    FileCase(
        "simulate_gif_is_a_directory",
        (("d.gif", DIR),),
        ("simulate", "--gif", "{tmp}/d.gif"),
        "is a directory",
    ),
    FileCase(
        "plot_out_is_a_directory",
        (("o.png", DIR),),
        ("plot", "risk-field", "--out", "{tmp}/o.png"),
        "is a directory",
    ),
    FileCase(
        "replay_file_is_a_directory",
        (("cx.json", DIR),),
        ("replay", "{tmp}/cx.json"),
        "cannot read counterexample file",
    ),
]


# --------------------------------------------------------------------------- faults


@dataclass(frozen=True)
class FaultCase:
    """A command run (``prepare(tmp, fixtures) -> argv``) while ``patch(monkeypatch)``
    makes the file system fail: it exits 2 with one ``error:`` line (the last line of
    stderr; progress lines may come before it) naming ``names``, no traceback. ``kept``:
    the paths under the working directory that must be exactly as they were (``("",)``:
    everything), and no temporary file may be left."""

    id: str
    patch: Callable[[Any], None]
    prepare: Callable[[Path, dict[str, Path]], tuple[str, ...]]
    names: str
    kept: tuple[str, ...] = ("",)


def _os_error(code: int) -> Callable[..., Any]:
    import os

    def fail(*args: Any, **kwargs: Any) -> Any:
        raise OSError(code, os.strerror(code), str(args[0]) if args else None)

    return fail


def _read_only_file_system(mp: Any) -> None:
    """statvfs says read-only (the check before any work)."""
    import os

    real = os.statvfs

    class ReadOnly:
        def __init__(self, result: Any) -> None:
            self._result = result
            self.f_flag = result.f_flag | os.ST_RDONLY

        def __getattr__(self, name: str) -> Any:
            return getattr(self._result, name)

    mp.setattr(os, "statvfs", lambda path: ReadOnly(real(path)))


def _no_write_permission(mp: Any) -> None:
    """access(W_OK) fails, as for a non-root user in a read-only directory."""
    import os

    real = os.access
    mp.setattr(os, "access", lambda p, mode, **kw: False if mode & os.W_OK else real(p, mode, **kw))


def _every_write_fails(code: int) -> Callable[[Any], None]:
    """Every open for writing, mkdir and rename fails with ``code`` (EROFS: a file system
    made read-only after the checks; ENOSPC: a full disk), whatever chmod says."""

    def patch(mp: Any) -> None:
        import builtins
        import io
        import os

        real_open, real_os_open = io.open, os.open
        fail = _os_error(code)

        def opened(file: Any, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
            if any(c in mode for c in "wax+"):
                fail(file)
            return real_open(file, mode, *args, **kwargs)

        def os_opened(path: Any, flags: int, *args: Any, **kwargs: Any) -> Any:
            if flags & (os.O_WRONLY | os.O_RDWR | os.O_CREAT | os.O_APPEND):
                fail(path)
            return real_os_open(path, flags, *args, **kwargs)

        mp.setattr(io, "open", opened)
        mp.setattr(builtins, "open", opened)
        mp.setattr(os, "open", os_opened)
        for name in ("mkdir", "replace", "rename"):
            mp.setattr(os, name, fail)

    return patch


def _write_text_fails(code: int) -> Callable[[Any], None]:
    def patch(mp: Any) -> None:
        mp.setattr(Path, "write_text", _os_error(code))

    return patch


def _checkpoint_writer_fails(mp: Any) -> None:
    """torch's zip writer failing as it does on a full disk (a RuntimeError)."""
    import torch

    def fail(*args: Any, **kwargs: Any) -> None:
        raise RuntimeError("[enforce fail at inline_container.cc:603] unexpected pos 64 vs 0")

    mp.setattr(torch, "save", fail)


def _records_append_fails(mp: Any) -> None:
    """Appending to evaluations.jsonl hits a full disk."""
    import errno

    real = Path.open

    def opened(self: Path, mode: str = "r", *args: Any, **kwargs: Any) -> Any:
        if "a" in mode and self.name == "evaluations.jsonl":
            _os_error(errno.ENOSPC)(self)
        return real(self, mode, *args, **kwargs)

    mp.setattr(Path, "open", opened)


def _argv(*argv: str) -> Callable[[Path, dict[str, Path]], tuple[str, ...]]:
    return lambda tmp, fx: tuple(a.format(tmp=tmp, run=fx["run"]) for a in argv)


def _resume_copy(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    run = _run_copy(tmp, fx)
    return ("train", "--resume", str(run), "--total-steps", "24")


def _campaign_half_done(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    out = _campaign_copy(tmp, fx)
    records = out / "evaluations.jsonl"
    records.write_text("".join(records.read_text().splitlines(keepends=True)[:2]))
    return (*FALSIFY, "--out", str(out))


def _campaign_done(tmp: Path, fx: dict[str, Path]) -> tuple[str, ...]:
    return (*FALSIFY, "--out", str(_campaign_copy(tmp, fx)))


EROFS, ENOSPC = 30, 28
SIMULATE_JSON = ("simulate", "--episodes", "1", "--max-cycles", "2", "--json", "{tmp}/o.json")
FAULT_CASES = [
    # refused before any work: the checks see a read-only file system or no permission
    FaultCase(
        "read_only_fs_simulate_json",
        _read_only_file_system,
        _argv(*SIMULATE_JSON),
        "is on a read-only file system",
    ),
    FaultCase(
        "read_only_fs_train_out",
        _read_only_file_system,
        _argv("train", "--out", "{tmp}/r", "--total-steps", "8"),
        "is on a read-only file system",
    ),
    FaultCase(
        "read_only_fs_falsify_out",
        _read_only_file_system,
        _argv(*FALSIFY, "--out", "{tmp}/c"),
        "is on a read-only file system",
    ),
    FaultCase(
        "read_only_fs_matrix_json",
        _read_only_file_system,
        _argv(*MATRIX_IDM, "--json", "{tmp}/m.json"),
        "is on a read-only file system",
    ),
    FaultCase(
        "no_permission_train_out",
        _no_write_permission,
        _argv("train", "--out", "{tmp}/r", "--total-steps", "8"),
        "is not writable (permission denied)",
    ),
    FaultCase(
        "no_permission_evaluate_json",
        _no_write_permission,
        _argv("evaluate", "{run}", "--json", "{tmp}/e.json"),
        "is not writable (permission denied)",
    ),
    FaultCase(
        "no_permission_bench_json",
        _no_write_permission,
        _argv("bench", "env", "--json", "{tmp}/b.json"),
        "is not writable (permission denied)",
    ),
    # met while writing: one line naming the file and the reason
    FaultCase(
        "read_only_simulate_json",
        _every_write_fails(EROFS),
        _argv(*SIMULATE_JSON),
        "o.json: Read-only file system",
    ),
    FaultCase(
        "read_only_train_new_run",
        _every_write_fails(EROFS),
        _argv("train", "--out", "{tmp}/r", "--total-steps", "8"),
        "Read-only file system",
    ),
    FaultCase(
        "read_only_resume", _every_write_fails(EROFS), _resume_copy, ".lock: Read-only file system"
    ),
    FaultCase(
        "read_only_falsify_new_campaign",
        _every_write_fails(EROFS),
        _argv(*FALSIFY, "--out", "{tmp}/c"),
        "c: Read-only file system",
    ),
    FaultCase(
        "read_only_falsify_resume",
        _every_write_fails(EROFS),
        _campaign_done,
        ".lock: Read-only file system",
    ),
    FaultCase(
        "read_only_adversary_train",
        _every_write_fails(EROFS),
        _argv(*ADVERSARY_TRAIN),
        "Read-only file system",
    ),
    FaultCase(
        "full_disk_simulate_json",
        _write_text_fails(ENOSPC),
        _argv(*SIMULATE_JSON),
        "o.json: No space left on device",
    ),
    FaultCase(
        "full_disk_evaluate_json",
        _write_text_fails(ENOSPC),
        _argv("evaluate", "{run}", "--episodes", "1", "--json", "{tmp}/e.json"),
        "e.json: No space left on device",
    ),
    FaultCase(
        "full_disk_matrix_json",
        _write_text_fails(ENOSPC),
        _argv(*MATRIX_IDM, "--json", "{tmp}/m.json"),
        "m.json: No space left on device",
    ),
    FaultCase(
        "full_disk_every_write_train",
        _every_write_fails(ENOSPC),
        _argv("train", "--out", "{tmp}/r", "--total-steps", "8"),
        "No space left on device",
    ),
    # the checkpoint already written survives a full disk at the next one
    FaultCase(
        "full_disk_checkpoint_on_resume",
        _checkpoint_writer_fails,
        _resume_copy,
        "checkpoint.pt: the checkpoint could not be written, is the disk full?",
        kept=("run/checkpoint.pt",),
    ),
    # the campaign's records already written survive a full disk at the next one
    FaultCase(
        "full_disk_campaign_records",
        _records_append_fails,
        _campaign_half_done,
        "evaluations.jsonl: No space left on device",
        kept=(
            "campaign/evaluations.jsonl",
            "campaign/counterexamples",
            "campaign/campaign.json",
            "campaign/report.md",
        ),
    ),
]


@dataclass
class Snapshot:
    """Every file under a folder with its size, modification time and bytes."""

    files: dict[str, tuple[int, int, bytes]] = field(default_factory=dict)

    @classmethod
    def of(cls, root: Path) -> Snapshot:
        snap = cls()
        for path in sorted(root.rglob("*")):
            if path.is_file():
                st = path.stat()
                snap.files[str(path.relative_to(root))] = (
                    st.st_size,
                    st.st_mtime_ns,
                    path.read_bytes(),
                )
            elif path.is_dir():
                snap.files[str(path.relative_to(root)) + "/"] = (0, 0, b"")
        return snap
