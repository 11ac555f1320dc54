"""Counterexamples found by campaigns, kept as regression tests (verification.pytest_plugin).

Each file in ``counterexamples/`` must still replay to the recorded trace hash and still
fail its spec. The files come from the cut_in campaign against the weakened stack
(``--shield off``, seed 0) reported in docs/verification.md.
"""

from pathlib import Path

from verification.pytest_plugin import counterexample_tests

FOLDER = Path(__file__).parent / "counterexamples"

test_counterexamples = counterexample_tests(FOLDER)


def test_an_empty_folder_gives_one_skipped_test(tmp_path):
    test = counterexample_tests(tmp_path)
    (mark,) = [m for m in test.pytestmark if m.name == "parametrize"]
    (param,) = mark.args[1]
    assert param.marks[0].name == "skip"


def test_the_folder_holds_counterexamples():
    assert len(list(FOLDER.glob("*.json"))) >= 2
