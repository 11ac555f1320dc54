"""Counterexamples as regression tests.

In a test module::

    from verification.pytest_plugin import counterexample_tests

    test_counterexamples = counterexample_tests("tests/verification/counterexamples")

collects one test per ``*.json`` file of the folder; each replays its counterexample and
asserts that the trace hash equals the recorded one and that the robustness has the
recorded sign (the counterexample still fails, or a shrunk file still fails). A folder
without files gives one skipped test. ``counterexample_tests(folder, fixed=True)`` keeps
counterexamples a change has fixed: each must now satisfy its spec.

As a plugin (``pytest -p verification.pytest_plugin --counterexamples DIR``) the option
parametrises any test that takes the ``counterexample_file`` argument, e.g. the one
`counterexample_tests` returns.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest


def _files(folder: str | Path, pattern: str) -> list[Path]:
    return sorted(Path(folder).glob(pattern))


def check_counterexample(path: str | Path) -> None:
    """Replay one counterexample file and assert hash equality and the robustness sign."""
    from verification.replay import replay_counterexample

    result = replay_counterexample(path)
    assert result.matches, (
        f"{path}: the replay's trace hash {result.trace_hash[:16]} differs from the recorded "
        f"{result.expected_hash[:16]}; the simulator, the ego or a dependency changed "
        f"(see the file's 'versions')"
    )
    assert result.same_verdict, (
        f"{path}: robustness {result.robustness:.4f} has another sign than the recorded "
        f"{result.recorded_robustness:.4f}"
    )


def check_fixed_counterexample(path: str | Path) -> None:
    """Replay a counterexample that a change has fixed: it was recorded failing (negative
    robustness) and its spec must now hold on the replayed episode. The trace hash is not
    compared: the fix changes the episode."""
    from verification.replay import replay_counterexample

    result = replay_counterexample(path)
    assert result.recorded_robustness < 0.0, (
        f"{path}: recorded with robustness {result.recorded_robustness:.4f}, not a failure"
    )
    assert result.robustness >= 0.0, (
        f"{path}: the spec fails again on the replayed episode (robustness "
        f"{result.robustness:.4f}); the fix it records has regressed"
    )


def counterexample_tests(
    folder: str | Path, pattern: str = "*.json", fixed: bool = False
) -> Callable[..., None]:
    """A test function parametrised over the counterexample files of ``folder``: each must
    replay exactly and still fail, or with ``fixed`` each must now satisfy its spec
    (`check_fixed_counterexample`)."""
    check = check_fixed_counterexample if fixed else check_counterexample
    files = _files(folder, pattern)
    params: list[Any] = [pytest.param(f, id=f.name) for f in files]
    if not params:
        params = [
            pytest.param(None, marks=pytest.mark.skip(reason=f"no counterexamples in {folder}"))
        ]

    @pytest.mark.parametrize("counterexample_file", params)
    def test_counterexample_replays(counterexample_file: Path) -> None:
        check(counterexample_file)

    return test_counterexample_replays


def pytest_addoption(parser: Any) -> None:
    parser.addoption(
        "--counterexamples",
        action="store",
        default=None,
        metavar="DIR",
        help="replay the counterexample files of DIR as regression tests",
    )


def pytest_generate_tests(metafunc: Any) -> None:
    folder = metafunc.config.getoption("--counterexamples", default=None)
    if folder and "counterexample_file" in metafunc.fixturenames:
        already = any(
            "counterexample_file" in m.args[0]
            for m in metafunc.definition.iter_markers("parametrize")
        )
        if not already:
            files = _files(folder, "*.json")
            metafunc.parametrize("counterexample_file", files, ids=[f.name for f in files])
