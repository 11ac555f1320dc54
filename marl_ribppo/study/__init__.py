"""Studies: ablations and baselines over seeds (``marl-ribppo experiment``), their
aggregate and the paper's figures (``marl-ribppo plot study``).

- `spec`: `StudySpec`, `load_spec` (a TOML file, or a shipped name such as ``paper``);
- `runner`: `run_study`, resumable, one run per (scenario, algorithm, seed);
- `aggregate`: ``results.json`` / ``results.md``;
- `plots`: Figs. 8-13.
"""

from __future__ import annotations

from marl_ribppo.study.spec import Run, StudySpec, load_spec, shipped_specs

__all__ = ["Run", "StudySpec", "load_spec", "shipped_specs"]
