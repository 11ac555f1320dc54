"""A generated corpus of malformed inputs: scenario files, API calls, CLI flags,
checkpoints, counterexample (replay) files, and run or campaign directories.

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
