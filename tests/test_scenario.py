"""Scenario files: shipped ones load; every kind of bad input is one clear error."""

import subprocess
import sys

import pytest

from marl_ribppo import list_scenarios, load_scenario, parallel_env
from marl_ribppo.scenario import ScenarioConfig, ScenarioError

SHIPPED = [
    "adversary",
    "brake_check",
    "cut_in",
    "cut_out",
    "dense",
    "free",
    "long_100m",
    "long_200m",
    "normal",
]

MINIMAL = """
name = "mine"
[ego]
lane = 1
[[hdv]]
lane = 1
x = [20.0, 30.0]
speed = 20.0
"""


def write(tmp_path, text, name="s.toml"):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


def test_shipped_scenarios_are_listed_and_load():
    assert sorted(list_scenarios()) == SHIPPED
    counts = {name: len(load_scenario(name).hdv) for name in SHIPPED}
    assert 4 <= counts["normal"] <= 6 and 4 <= counts["dense"] <= 6
    assert counts["dense"] > counts["normal"]
    assert load_scenario("long_100m").goal_distance == 100.0
    assert load_scenario("long_200m").goal_distance == 200.0
    assert [h.policy for h in load_scenario("cut_in").hdv].count("cut_in") == 1
    assert [h.policy for h in load_scenario("brake_check").hdv].count("brake_check") == 1
    adversary = load_scenario("adversary")  # the adversary (HDV 0) left of the ego, 5-45 m on
    assert adversary.hdv[0].lane == 0 and adversary.hdv[0].x == (5.0, 45.0)


def test_defaults_match_the_paper_setup():
    c = load_scenario("normal")
    assert (c.lane_count, c.lane_width) == (3, 4.0)
    assert (c.simulation_frequency, c.policy_frequency, c.frames_per_step) == (10, 2, 5)
    assert c.ego.desired_speed == (23.0, 25.0) and c.ego.max_speed == 40.0
    assert c.mpc.dt == 0.5


def test_path_and_config_object_and_dict(tmp_path):
    path = write(tmp_path, MINIMAL)
    c = load_scenario(path)
    assert c.name == "mine" and c.hdv[0].speed == (20.0, 20.0)
    assert load_scenario(c) is c
    again = load_scenario(c.to_dict())
    assert again.to_dict() == c.to_dict()
    env = parallel_env(path)
    assert env.config.name == "mine"


def test_overrides_are_validated_like_the_file():
    c = load_scenario("normal", duration=12.5, ego={"desired_speed": 24.0})
    assert c.duration == 12.5 and c.ego.desired_speed == (24.0, 24.0)
    assert c.ego.lane == 1  # the rest of the [ego] table is kept
    with pytest.raises(ScenarioError, match="unknown key 'duraton'.*did you mean 'duration'"):
        load_scenario("normal", duraton=3.0)
    with pytest.raises(ScenarioError, match="lane_count: must be in \\[1, 8\\], got 0"):
        parallel_env("normal", lane_count=0)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("lane_cuont = 3", r"unknown key 'lane_cuont'; did you mean 'lane_count'\?"),
        ("lane_count = 'three'", r"lane_count: must be an integer, got str 'three'"),
        ("lane_width = 40.0", r"lane_width: must be in \[2.5, 6.0\] m, got 40.0"),
        ("duration = -1.0", r"duration: must be in \(0.0, 3600.0\] s, got -1.0"),
        (
            "policy_frequency = 3",
            r"policy_frequency \(3 Hz\) must divide simulation_frequency \(10 Hz\)",
        ),
        ("[ego]\nlane = 5", r"ego.lane: must be in \[0, 2\] for 3 lanes, got 5"),
        ("[ego]\nspeed = [25.0, 20.0]", r"ego.speed: range \[low, high\] has low > high"),
        ("[ego]\naction = 'teleport'", r"ego.action: must be one of 'discrete', 'continuous'"),
        ("[ego]\nfront_gap_constraint = 1", r"ego.front_gap_constraint: must be true or false"),
        (
            "[observation]\nvehicle_count = 3",
            r"observation.vehicle_count: unknown key.*did you mean 'vehicles_count'",
        ),
        ("[[hdv]]\nlane = 1\nx = 2.0", r"ego and hdv\[0\] can overlap at spawn in lane 1"),
        (
            "[[hdv]]\nlane = 0\nx = [0.0, 10.0]\n[[hdv]]\nlane = 0\nx = [12.0, 20.0]",
            r"hdv\[0\] and hdv\[1\] can overlap at spawn in lane 0",
        ),
        ("[[hdv]]\nlane = 3\nx = 20.0", r"hdv\[0\].lane: must be in \[0, 2\]"),
        (
            "[[hdv]]\nlane = 0\nspeed = 99.0",
            r"hdv\[0\].speed: must be in \[0.0, 40.0\] m/s, got 99.0",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'cutin'",
            r"hdv\[0\].policy: unknown HDV policy 'cutin'; did you mean 'cut_in'\?",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'cut_in'\nparams = { gapp = 3.0 }",
            r"hdv\[0\].params.gapp: unknown key 'gapp'; did you mean 'gap'\?",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'brake_check'\nparams = { deceleration = 30.0 }",
            r"hdv\[0\].params.deceleration: must be in \[0.0, 10.0\]",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'replay'\nparams = { commands = [1, 'JUMP'] }",
            r"params.commands\[1\]: expected a meta-action",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'replay'\nparams = { commands = [[20.0, 0.0]] }",
            r"params.commands\[0\]: acceleration must be in \[-10, 10\]",
        ),
        (
            "[[hdv]]\nlane = 0\nidm = { time_wanted = -2.0 }",
            r"hdv\[0\].idm.time_wanted: must be in \[0.0, 10.0\] s",
        ),
        (
            "[[hdv]]\nlane = 0\npolicy = 'external'\nparams = { a = 1 }",
            r"policy 'external' takes no parameters",
        ),
        ("lane_count = [", r"malformed TOML"),
    ],
)
def test_invalid_files_give_one_line_errors(tmp_path, text, message):
    path = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=message) as info:
        load_scenario(path)
    assert "\n" not in str(info.value)
    assert str(info.value).startswith(path)


def test_errors_surface_at_construction_not_at_reset(tmp_path):
    path = write(tmp_path, "[[hdv]]\nlane = 1\nx = 2.0")
    with pytest.raises(ScenarioError):
        parallel_env(path)


def test_missing_file_and_unknown_name():
    with pytest.raises(ScenarioError, match="scenario file not found"):
        load_scenario("no/such/file.toml")
    with pytest.raises(ScenarioError, match="unknown scenario 'normall'; did you mean 'normal'"):
        load_scenario("normall")


def test_config_objects_are_frozen():
    c = load_scenario("normal")
    assert isinstance(c, ScenarioConfig)
    with pytest.raises(AttributeError):
        c.duration = 3.0  # type: ignore[misc]


def test_cli_lists_and_validates(tmp_path):
    good = write(tmp_path, MINIMAL, "good.toml")
    bad = write(tmp_path, "lane_cuont = 3", "bad.toml")
    run = [sys.executable, "-m", "marl_ribppo.cli", "scenarios"]
    out = subprocess.run(run, capture_output=True, text=True, check=True).stdout
    assert all(name in out for name in SHIPPED)
    ok = subprocess.run([*run, "validate", good], capture_output=True, text=True)
    assert ok.returncode == 0 and "ok:" in ok.stdout and "1 HDVs" in ok.stdout
    ko = subprocess.run([*run, "validate", bad], capture_output=True, text=True)
    assert ko.returncode == 1
    assert "did you mean 'lane_count'" in ko.stderr and "Traceback" not in ko.stderr


def _doomed_starts(name, episodes, **overrides):
    """Episodes of ``name`` whose first state has a vehicle ahead in the ego's lane that the
    ego, braking at 6 m/s^2 at once, could not stop behind if it braked at 8 m/s^2."""
    env = parallel_env(load_scenario(name, simulator="numpy", **overrides))
    doomed = 0
    for seed in range(episodes):
        env.reset(seed=seed)
        state = env.traffic_state()
        ego_v = float(state.vx[0])
        for j in range(1, len(state.x)):
            if state.lane[j] == state.lane[0] and state.x[j] > state.x[0]:
                gap = float(state.x[j] - state.x[0]) - 5.0
                if gap + float(state.vx[j]) ** 2 / 16.0 < ego_v**2 / 12.0:
                    doomed += 1
                    break
    env.close()
    return doomed


def test_a_plausible_start_draws_again_a_vehicle_inside_the_fail_safe_distance():
    # free's HDV ahead spawns 15-60 m ahead at 15-28 m/s: as drawn, about 1 in 14 episodes
    # begins with a contact no braking avoids if that vehicle brakes hard
    assert _doomed_starts("free", 150, start="any") > 0
    assert _doomed_starts("free", 150) == 0  # the shipped scene says start = "plausible"
    # the other HDVs' draws and the stream of a start = "any" scenario are untouched
    a = parallel_env(load_scenario("normal", simulator="numpy"))
    b = parallel_env(load_scenario("normal", simulator="numpy", start="plausible"))
    a.reset(seed=3)
    b.reset(seed=3)
    assert a.state().tobytes() == b.state().tobytes()


def test_a_plausible_start_that_no_draw_can_meet_is_refused_at_load():
    with pytest.raises(ScenarioError, match=r"hdv\[0\]: start = 'plausible'.*fail-safe distance"):
        load_scenario(
            "normal", start="plausible", hdv=[{"lane": 1, "x": [10.0, 20.0], "speed": [0.0, 2.0]}]
        )
    with pytest.raises(ScenarioError, match="start"):
        load_scenario("normal", start="safe")
