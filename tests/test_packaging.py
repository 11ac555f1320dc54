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
