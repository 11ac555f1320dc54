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
    assert namespace["obs"].shape[0] == 64 and namespace["rewards"].shape == (64,)


def test_setup_commands_are_the_ci_ones():
    text = README.read_text()
    ci = (README.parent / ".ci" / "run").read_text()
    venv = (README.parent / ".ci" / "venv.sh").read_text()  # what .ci/run installs first
    assert "python -m pytest -n 2" in text and "python -m pytest -n 2" in ci
    assert ". .ci/venv.sh" in ci and ci.index("fresh_venv") < ci.index(
        'pip install --quiet -e ".[dev]"'
    )
    assert "pip install torch==2.13.0" in text and "pip install --quiet torch==2.13.0" in venv


def _command_lines():
    """Every ``marl-ribppo ...`` line of the README's bash blocks, comments stripped."""
    import shlex

    lines = []
    for block in re.findall(r"```bash\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.splitlines():
            if line.startswith("marl-ribppo "):
                lines.append(shlex.split(line, comments=True)[1:])
    return lines


def test_every_readme_command_line_parses():
    from marl_ribppo.cli import build_parser

    lines = _command_lines()
    commands = {argv[0] for argv in lines}
    for wanted in ("adversary", "robust-train", "matrix", "experiment", "falsify", "replay"):
        assert wanted in commands, f"the README shows no {wanted} command"
    parser = build_parser()
    for argv in lines:
        try:
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse rejected the line
            raise AssertionError(f"README command does not parse: {' '.join(argv)}") from exc
        assert callable(args.func)
