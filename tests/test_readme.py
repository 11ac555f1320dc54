"""The README's Python quick-start runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_quick_start_runs():
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "README has no python block"
    namespace: dict = {}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    assert namespace["state"].n_vehicles == 5
    assert namespace["par"].max_cycles == 100


def test_setup_commands_are_the_ci_ones():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    assert "python -m pytest -n 2" in text and "python -m pytest -n 2" in ci
    assert "pip install torch==2.13.0" in text and "torch==2.13.0" in ci
