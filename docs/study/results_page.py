"""Fill the generated blocks of docs/results.md from a study's aggregate.

    python docs/study/results_page.py [--study docs/study/paper]
        [--front-gap docs/study/ribppo_front_gap_on] [--page docs/results.md] [--check]

The study directory holds what `marl-ribppo experiment paper --report-only` wrote
(`results.md`, `results.json`) beside the finished runs' `runs/<scenario>/<algo>/seed_<k>/`
(`timing.json`). Each block of the page sits between `<!-- begin NAME -->` and
`<!-- end NAME -->` and is replaced whole:

- `status`: how many of the study's runs are finished, and which;
- `variants`, `baselines`, `target`: the sections of the study's `results.md` with those
  headings ("Against the paper");
- `runs`: one row per finished run (evaluated metrics from `results.json`, training time
  from `timing.json`);
- `training`: the tables of training return and collision rate by tenth of the budget;
- `dense`: the study's table for the dense flow;
- `front_gap`: the runs of the front-gap study (`--front-gap`, a study directory of
  `docs/study/ribppo_front_gap_on.toml`) and whether they meet RIBPPO-S's target.

`--check` changes nothing and exits 1 if the page is not what the study gives.
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SECTIONS = {
    "variants": "### RIBPPO-S and its ablations (Figs. 8-9)",
    "baselines": "### RIBPPO-S against the baselines (Figs. 10-11)",
    "target": "### The target for RIBPPO-S on `normal`",
}
BLOCK = re.compile(r"(<!-- begin (\w+) -->\n)(.*?)(<!-- end \2 -->)", re.DOTALL)


def sections(text: str) -> dict[str, str]:
    """Heading line -> its body (up to the next heading), stripped."""
    out: dict[str, list[str]] = {}
    current = None
    for line in text.splitlines():
        if line.startswith("#"):
            current = line.strip()
            out[current] = []
        elif current is not None:
            out[current].append(line)
    return {heading: "\n".join(body).strip() for heading, body in out.items()}


def _seeds(seeds: list[int]) -> str:
    """0, 1, 2, 4 -> '0-2 and 4'."""
    spans: list[list[int]] = []
    for k in sorted(seeds):
        if spans and k == spans[-1][-1] + 1:
            spans[-1].append(k)
        else:
            spans.append([k])
    parts = [f"{s[0]}-{s[-1]}" if len(s) > 2 else ", ".join(map(str, s)) for s in spans]
    return parts[0] if len(parts) == 1 else ", ".join(parts[:-1]) + " and " + parts[-1]


def _finished(results: dict) -> list[tuple[str, str, list[int]]]:
    """(scenario, algorithm, seeds) of every cell of a study's results.json."""
    cells = {k: v for k, v in results.items() if k not in ("failed", "study")}
    return [
        (scenario, algo, sorted(int(k) for k in metrics["return_raw"]["per_seed"]))
        for scenario, algos in cells.items()
        for algo, metrics in algos.items()
    ]


def _status(results: dict) -> str:
    finished = _finished(results)
    done = sum(len(seeds) for _, _, seeds in finished)
    which = "; ".join(
        f"`{s}/{a}` seed{'s' if len(seeds) > 1 else ''} {_seeds(seeds)}" for s, a, seeds in finished
    )
    total = int(results["study"]["runs"])
    verb = "is" if done == 1 else "are"
    text = f"All {total} of its runs are finished" if done == total > 1 else ""
    text = text or f"{done} of its {total} run{'s' if total > 1 else ''} {verb} finished"
    text += f": {which}." if finished else "."
    if results["failed"]:
        text += " Failed: " + ", ".join(f"`{f['run']}`" for f in results["failed"]) + "."
    return text


def _run_rows(study: Path, results: dict) -> str:
    """One table row per finished run of ``study``."""
    rows = [
        "| run | return (raw) | mean speed [m/s] | speed variance | collisions / 100 episodes "
        "| lane changes / km | training [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for scenario, algo, seeds in _finished(results):
        for k in seeds:
            timing = json.loads(
                (study / "runs" / scenario / algo / f"seed_{k}" / "timing.json").read_text()
            )
            v = {m: float(c["per_seed"][str(k)]) for m, c in results[scenario][algo].items()}
            rows.append(
                f"| `{scenario}/{algo}` seed {k} | {v['return_raw']:.2f} "
                f"| {v['mean_speed']:.2f} | {v['speed_var']:.2f} "
                f"| {v['collisions_per_100_episodes']:g} "
                f"| {v['lane_changes_per_km']:.1f} | {timing['train_seconds']:,.0f} |"
            )
    return "\n".join(rows)


def blocks(study: Path, front_gap: Path | None = None) -> dict[str, str]:
    """The generated text of every block (module docstring)."""
    report = sections((study / "results.md").read_text(encoding="utf-8"))
    results = json.loads((study / "results.json").read_text(encoding="utf-8"))
    out = {"status": _status(results)}
    for name, heading in SECTIONS.items():
        out[name] = report.get(heading, "No finished runs yet.")
    out["runs"] = _run_rows(study, results)
    training = [
        f"{heading.lstrip('# ')}:\n\n{body.split(chr(10) + chr(10), 1)[-1]}"
        for heading, body in report.items()
        if heading.startswith("## Training on ")
    ]
    out["training"] = "\n\n".join(training) or "No finished runs yet."
    out["dense"] = report.get("## dense", "No finished runs on `dense` yet.")
    if front_gap is not None:
        out["front_gap"] = _front_gap(front_gap)
    return out


def _front_gap(study: Path) -> str:
    """The front-gap study's status, its runs, and the target line."""
    from marl_ribppo.study.paper import target_lines

    path = study / "results.json"
    if not path.is_file():
        return "None of its runs is finished yet."
    results = json.loads(path.read_text(encoding="utf-8"))
    text = [_status(results)]
    if _finished(results):
        episodes = int(results["study"]["eval_episodes"])
        target = target_lines(results["normal"].get("ribppo-s"), "normal", episodes)
        text += ["", _run_rows(study, results), "", *target[2:]]
    return "\n".join(text).strip()


def fill(page: str, generated: dict[str, str]) -> str:
    """``page`` with each block's text replaced; a block the page lacks is an error."""
    missing = set(generated) - {m.group(2) for m in BLOCK.finditer(page)}
    if missing:
        raise SystemExit(f"results_page: the page has no block {', '.join(sorted(missing))}")
    return BLOCK.sub(lambda m: m.group(1) + generated[m.group(2)] + "\n" + m.group(4), page)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--study", type=Path, default=ROOT / "docs" / "study" / "paper")
    parser.add_argument(
        "--front-gap", type=Path, default=ROOT / "docs" / "study" / "ribppo_front_gap_on"
    )
    parser.add_argument("--page", type=Path, default=ROOT / "docs" / "results.md")
    parser.add_argument("--check", action="store_true", help="exit 1 if the page is stale")
    args = parser.parse_args(argv)
    page = args.page.read_text(encoding="utf-8")
    new = fill(page, blocks(args.study, args.front_gap))
    if args.check:
        if new != page:
            print(f"{args.page}: not what {args.study} gives; run {Path(__file__).name}")
            return 1
        return 0
    args.page.write_text(new, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
