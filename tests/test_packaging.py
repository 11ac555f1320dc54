"""The wheel ships both packages, py.typed and the scenario files, and works installed."""

import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    pytest.importorskip("hatchling")
    out = tmp_path_factory.mktemp("dist")
    subprocess.run(
        [sys.executable, "-m", "hatchling", "build", "-t", "wheel", "-d", str(out)],
        cwd=ROOT,
        check=True,
        capture_output=True,
    )
    (path,) = out.glob("marl_ribppo-*.whl")
    return path


def test_wheel_contents(wheel):
    names = set(zipfile.ZipFile(wheel).namelist())
    shipped = {p.name for p in (ROOT / "scenarios").glob("*.toml")}
    assert {f"marl_ribppo/scenarios/{n}" for n in shipped} <= names
    assert {
        "marl_ribppo/py.typed",
        "verification/__init__.py",
        "marl_ribppo/highway_v0.py",
    } <= names
    entry = next(n for n in names if n.endswith("entry_points.txt"))
    assert "marl-ribppo = marl_ribppo.cli:main" in zipfile.ZipFile(wheel).read(entry).decode()


def test_installed_wheel_finds_its_scenarios(wheel, tmp_path):
    target = tmp_path / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(target)
    code = (
        "import sys; sys.path.insert(0, sys.argv[1]);"
        "import marl_ribppo;"
        "assert marl_ribppo.__file__.startswith(sys.argv[1]), marl_ribppo.__file__;"
        "paths = marl_ribppo.list_scenarios();"
        "assert all(str(p).startswith(sys.argv[1]) for p in paths.values()), paths;"
        "env = marl_ribppo.parallel_env('normal', max_cycles=2); env.reset(seed=0);"
        "print(sorted(paths))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(target)], cwd=tmp_path, capture_output=True, text=True
    )
    assert out.returncode == 0, out.stderr
    assert "normal" in out.stdout and "cut_in" in out.stdout


def test_the_minimum_versions_job_installs_the_declared_lower_bounds():
    # .ci/minimum-constraints.txt pins every main dependency with a lower bound to a release
    # of that bound's major.minor series, at or above it: the job tests what we declare.
    import re
    import tomllib

    from packaging.version import Version

    root = Path(__file__).resolve().parent.parent
    deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"]
    lower = {}
    for dep in deps:
        m = re.match(r"([A-Za-z0-9_.-]+)\s*>=\s*([0-9.]+)", dep)
        if m:
            lower[m.group(1).lower().replace("_", "-")] = Version(m.group(2))
    pinned = {}
    for line in (root / ".ci" / "minimum-constraints.txt").read_text().splitlines():
        line = line.split("#")[0].strip()
        if line:
            name, version = line.split("==")
            pinned[name.lower().replace("_", "-")] = Version(version)
    assert set(pinned) == set(lower)
    for name, bound in lower.items():
        assert pinned[name] >= bound, name
        assert pinned[name].release[:2] == bound.release[:2], name


FAKE_PYTHON3 = """#!/bin/sh
# Stands in for python3: `-m venv DIR` makes DIR/bin/activate, `-m pip ...` logs its arguments.
if [ "$2" = venv ]; then mkdir -p "$3/bin" && : > "$3/bin/activate"; fi
if [ "$2" = pip ]; then echo "$@" >> "$PIP_LOG"; fi
"""


def _fresh_venv(tmp_path, arg):
    bin_dir, tmp = tmp_path / "bin", tmp_path / "tmp"
    bin_dir.mkdir()
    tmp.mkdir()
    fake = bin_dir / "python3"
    fake.write_text(FAKE_PYTHON3)
    fake.chmod(0o755)
    (bin_dir / "python").symlink_to(fake)
    script = (
        f". .ci/venv.sh && fresh_venv {arg} && echo ${{CI_TMP_DIR:-none}}"
        ' && if [ -n "${CI_TMP_DIR:-}" ]; then ls "$CI_TMP_DIR"; fi'
    )
    env = {
        "PATH": f"{bin_dir}:/usr/bin:/bin",
        "TMPDIR": str(tmp),
        "PIP_LOG": str(tmp_path / "pip.log"),
    }
    out = subprocess.run(["bash", "-c", script], cwd=ROOT, env=env, capture_output=True, text=True)
    return out, tmp, (tmp_path / "pip.log").read_text()


def test_ci_removes_the_virtual_environment_it_made_itself(tmp_path):
    out, tmp, pip_log = _fresh_venv(tmp_path, "")
    assert out.returncode == 0, out.stderr
    made, listing = out.stdout.split()
    assert Path(made).parent == tmp and listing == "venv"  # there while the script ran...
    assert list(tmp.iterdir()) == []  # ...and is gone once it exits
    assert pip_log.split() == ["-m", "pip", "install", "--quiet", "torch==2.13.0"]


def test_ci_keeps_a_virtual_environment_the_caller_names(tmp_path):
    keep = tmp_path / "kept"
    out, tmp, _ = _fresh_venv(tmp_path, str(keep))
    assert out.returncode == 0 and out.stdout.split() == ["none"], out.stderr
    assert (keep / "bin" / "activate").is_file() and list(tmp.iterdir()) == []
