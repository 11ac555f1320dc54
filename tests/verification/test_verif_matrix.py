"""`marl-ribppo matrix`: the JSON's keys, intervals that contain their means, the same
opponents for every ego, and one-line errors for bad opponents."""

import json
import math

import pytest

from marl_ribppo.cli import main
from verification.matrix import episode_scenario, parse_opponent, run_matrix

KEYS = {
    "ego_at_fault_rate",
    "collision_rate",
    "own_breaks_per_1000_steps",
    "mean_speed",
    "risky_time_fraction",
    "episodes",
    "own_breaks",
    "monitored_steps",
}
COUNTS = {"episodes", "own_breaks", "monitored_steps"}


def test_the_matrix_json_and_heatmap(tmp_path, capsys):
    js, png = tmp_path / "m.json", tmp_path / "m.png"
    argv = ["matrix", "--egos", "greedy", "--opponents", "idm,cut_in,tailgate"]
    assert main([*argv, "--episodes", "3", "--json", str(js), "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert "ego_at_fault_rate (3 episodes per cell, seed 0)" in out
    data = json.loads(js.read_text())
    assert set(data["cells"]) == {"greedy"}
    assert set(data["cells"]["greedy"]) == {"idm", "cut_in", "tailgate"}
    for cell in data["cells"]["greedy"].values():
        assert set(cell) == KEYS and cell["episodes"] == 3
        assert 0 <= cell["own_breaks"] <= cell["monitored_steps"] and cell["monitored_steps"] >= 3
        assert cell["own_breaks_per_1000_steps"]["mean"] == pytest.approx(
            1000.0 * cell["own_breaks"] / cell["monitored_steps"]
        )
        for key in KEYS - COUNTS:
            assert set(cell[key]) == {"mean", "ci_low", "ci_high"}
            assert cell[key]["ci_low"] <= cell[key]["mean"] <= cell[key]["ci_high"] + 1e-12
    assert png.stat().st_size > 5000
    # The saved matrix redrawn without running anything: the same table, a new heatmap.
    again = tmp_path / "again.png"
    assert main(["matrix", "--from-json", str(js), "--out", str(again)]) == 0
    assert capsys.readouterr().out.startswith(out.split("wrote")[0])
    assert again.stat().st_size > 5000
    # A hand-edited file with a rate outside [0, 1], a nan, or no episodes is refused.
    for edit, message in (
        (lambda d: d["cells"]["greedy"]["idm"]["ego_at_fault_rate"].update(mean=7.5), "[0, 1]"),
        (lambda d: d["cells"]["greedy"]["idm"]["collision_rate"].update(ci_low=math.nan), "[0, 1]"),
        (lambda d: d.update(episodes=0), "positive integer"),
    ):
        data = json.loads(js.read_text())
        edit(data)
        bad = tmp_path / "bad.json"
        bad.write_text(json.dumps(data))
        assert main(["matrix", "--from-json", str(bad)]) == 2
        assert message in capsys.readouterr().err


def test_a_users_own_scene_is_an_opponent(tmp_path, capsys):
    """``scenario:FILE``: the file's HDVs and draws, the ego's stack on; seed k, scene k."""
    scene = tmp_path / "mine.toml"
    scene.write_text(
        'name = "mine"\nlane_count = 2\nduration = 5.0\n[[hdv]]\nlane = 1\n'
        "x = [20.0, 30.0]\nspeed = [10.0, 12.0]\n"
    )
    opponent = parse_opponent(f"scenario:{scene}")
    a = episode_scenario(opponent, "greedy", 5)
    assert a["lane_count"] == 2 and len(a["hdv"]) == 1 and a["duration"] == 5.0
    assert a["shield"]["mode"] == "replace" and a["ego"]["front_gap_constraint"] is True
    js = tmp_path / "m.json"
    argv = ["matrix", "--egos", "greedy", "--opponents", f"idm,scenario:{scene}"]
    assert main([*argv, "--episodes", "2", "--simulator", "numpy", "--json", str(js)]) == 0
    cells = json.loads(js.read_text())["cells"]["greedy"]
    assert set(cells) == {"idm", f"scenario:{scene}"}
    assert cells[f"scenario:{scene}"]["episodes"] == 2
    capsys.readouterr()
    # the scene file is read: --json over it is refused before any work
    assert main([*argv, "--episodes", "1", "--json", str(scene)]) == 2
    assert "which this command reads" in capsys.readouterr().err


def test_every_ego_meets_the_same_opponents():
    """Episode k's scene depends on the opponent and the seed, not on the ego."""
    family = parse_opponent("cut_in")
    a = episode_scenario(family, "greedy", 5)
    b = episode_scenario(family, "greedy", 5)
    c = episode_scenario(family, "greedy", 6)
    assert a == b and a["hdv"] != c["hdv"]
    assert a["shield"]["mode"] == "replace" and a["ego"]["front_gap_constraint"] is True
    twice = run_matrix(["greedy", "greedy"], ["squeeze"], 2, seed=3)
    assert twice["cells"]["greedy"]["squeeze"]["episodes"] == 2


@pytest.mark.parametrize(
    ("opponents", "names"),
    [
        ("idm,cutin", "unknown opponent 'cutin'; did you mean 'cut_in'"),
        ("adversary:/no/such/run", "adversary run '/no/such/run' not found"),
        ("scenario:/no/such.toml", "opponent 'scenario:/no/such.toml': "),
        ("scenario:", "give a scenario file or name after 'scenario:'"),
        ("scenario:nromal", "unknown scenario 'nromal'; did you mean"),
    ],
)
def test_bad_opponents_are_one_line_errors(opponents, names, capsys):
    assert main(["matrix", "--egos", "greedy", "--opponents", opponents, "--episodes", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (["matrix"], "--egos"),
        (["matrix", "--from-json", "{bad}"], "is not a matrix written by --json"),
        (["matrix", "--from-json", "{missing}"], "cannot read"),
        (["matrix", "--from-json", "{bad}", "--egos", "greedy"], "without --egos"),
    ],
)
def test_bad_matrix_invocations_are_one_line_errors(argv, names, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text('{"egos": ["greedy"]}')
    filled = [a.format(bad=bad, missing=tmp_path / "none.json") for a in argv]
    assert main(filled) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and names in err[0]


def test_the_matrix_on_numpy_is_the_matrix_on_highway_env():
    on_highway = run_matrix(["greedy"], ["cut_in", "tailgate"], 2, seed=3)
    on_numpy = run_matrix(["greedy"], ["cut_in", "tailgate"], 2, seed=3, simulator="numpy")
    assert "simulator" not in on_highway and on_numpy.pop("simulator") == "numpy"
    assert on_numpy == on_highway
    scene = episode_scenario(parse_opponent("cut_in"), "greedy", 0, "numpy")
    assert scene["simulator"] == "numpy"
    assert episode_scenario(parse_opponent("cut_in"), "greedy", 0)["simulator"] == "highway"


def _tree(root):
    """Every path under ``root`` with its bytes and modification time (None: a folder)."""
    return {
        p: (p.read_bytes(), p.stat().st_mtime_ns) if p.is_file() else None
        for p in sorted(root.rglob("*"))
    }


@pytest.mark.parametrize(
    ("argv", "names"),
    [
        (
            ["--from-json", "{saved}", "--json", "{saved}"],
            "--json: {saved} is the matrix given with --from-json, which this command reads",
        ),
        (
            ["--from-json", "{saved}", "--out", "{saved}"],
            "--out: {saved} is the matrix given with --from-json, which this command reads",
        ),
        (
            ["--egos", "greedy", "{ego}", "--json", "{ego}/config.toml"],
            "--json: {ego}/config.toml lies inside the ego run {ego}, which this command reads",
        ),
        (
            ["--egos", "{ego}", "--out", "{ego}/plots/heatmap.png"],
            "--out: {ego}/plots/heatmap.png lies inside the ego run {ego}",
        ),
        (
            ["--egos", "greedy", "--opponents", "idm,adversary:{adv}", "--json", "{adv}/m.json"],
            "--json: {adv}/m.json lies inside the adversary run {adv}",
        ),
        (
            ["--egos", "greedy", "--json", "{tmp}/both", "--out", "{tmp}/both"],
            "--out: {tmp}/both is also the --json output",
        ),
    ],
    ids=[
        "json_over_from_json",
        "out_over_from_json",
        "json_in_ego",
        "out_in_ego",
        "in_adversary",
        "json_is_out",
    ],
)
def test_an_output_over_what_the_matrix_reads_is_refused_before_any_work(
    argv, names, tmp_path, capsys
):
    saved = tmp_path / "saved.json"
    assert (
        main(
            [
                "matrix",
                "--egos",
                "greedy",
                "--opponents",
                "idm",
                "--episodes",
                "1",
                "--json",
                str(saved),
            ]
        )
        == 0
    )
    # The directories as the matrix would read them: nothing in them is loaded before the
    # outputs are checked, so their contents need not be a trained run.
    ego, adv = tmp_path / "ego", tmp_path / "adv"
    for run in (ego, adv):
        run.mkdir()
        (run / "config.toml").write_text('algo = "ppo"\n')
        (run / "checkpoint.pt").write_bytes(b"weights")
    values = {"saved": saved, "ego": ego, "adv": adv, "tmp": tmp_path}
    before = _tree(tmp_path)
    capsys.readouterr()
    assert main(["matrix", *[a.format(**values) for a in argv]]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("marl-ribppo: error: "), captured.err
    assert names.format(**values) in err[0]
    assert captured.out == ""  # no table: nothing ran
    assert _tree(tmp_path) == before


def test_numpy_episodes_step_as_one_batch_with_the_records_one_by_one(monkeypatch):
    """On the numpy simulator a cell's episodes are the scenes of one batch (one per road
    and vehicle count); each record is the one its episode gives alone."""
    from marl_ribppo.env import vector
    from verification import matrix

    tasks = [("greedy", o, 3 + k, "numpy") for o in ("cut_in", "tailgate") for k in range(3)]
    sizes: list[int] = []
    real = vector.batch_for

    def spy(config, scenes):
        sizes.append(scenes)
        return real(config, scenes)

    monkeypatch.setattr(vector, "batch_for", spy)
    together = matrix.run_cell_episodes(tasks)
    assert sum(sizes) == 6 and max(sizes) >= 3  # two families' episodes, batched
    sizes.clear()
    alone = [matrix.run_cell_episode(t) for t in tasks]
    assert sizes == [1] * 6
    assert together == alone
    two = run_matrix(["greedy"], ["cut_in", "tailgate"], 3, seed=3, simulator="numpy", workers=2)
    one = run_matrix(["greedy"], ["cut_in", "tailgate"], 3, seed=3, simulator="numpy")
    assert two == one
