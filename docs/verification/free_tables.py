"""The free family's tables: ego-at-fault rates per ego, and evaluations to the first
counterexample per sampler (docs/verification.md, "The free family: tables").

    python docs/verification/free_tables.py DIR [--out docs/verification/free/tables.json]

DIR holds the campaigns, made by::

    marl-ribppo falsify --family free --sampler random --budget 10000 --workers 2 --seed 0 \\
        --simulator numpy --ego EGO --out DIR/uniform_NAME          # NAME: run, greedy, ...
    marl-ribppo falsify --family free --sampler SAMPLER --budget 1000 --workers 2 \\
        --seed K --simulator numpy --ego runs/main --out DIR/SAMPLER_run_seedK

Reads every ``evaluations.jsonl`` (the campaign's records, nothing re-run), prints the
tables in markdown and writes them as JSON: per ego the evaluations, the ego-at-fault count
with its Clopper-Pearson 95% interval, how many of those the RSS invariant monitor also
counts an own break in (the others: the ego responded properly to a situation it did not
make, usually a spawn inside its stopping distance; ``--rejudge`` counts them again with
this code's monitor and also counts those whose scene began with the ego already inside
an RSS distance, and those with neither), the rules that decided them and the wall clock
(``DIR/uniform_NAME.start`` / ``.end``, seconds since the epoch, when present); per sampler
and seed the index of the first failing evaluation (1-based: evaluations needed).
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from verification.report import clopper_pearson

EGOS = ("run", "greedy", "random", "faster")


def records(campaign: Path) -> list[dict[str, Any]]:
    lines = (campaign / "evaluations.jsonl").read_text().splitlines()
    return [json.loads(line) for line in lines if line.strip()]


@functools.cache
def _config(campaign: str) -> Any:
    """A recorded campaign's config (read once per process)."""
    from verification.campaign import saved_config

    return saved_config(Path(campaign))


def _judge(job: tuple[str, dict[str, Any]]) -> tuple[int, int, bool]:
    """(index, own breaks, spawned unsafe) of one recorded evaluation, re-run."""
    from marl_ribppo.rss_monitor import rss_invariant
    from verification.campaign import recorded_trace

    campaign, rec = job
    trace = recorded_trace(Path(campaign), rec, _config(campaign))
    return int(rec["index"]), rss_invariant(trace).own_breaks, spawned_unsafe(trace)


def rejudge(campaign: Path, recs: list[dict[str, Any]], every: bool = False) -> None:
    """Re-run the failing evaluations of ``campaign`` (``every``: all of them) and count
    their own breaks with this code's monitor (the trace must be the recorded one: same
    stack, same episode), on two processes."""
    import multiprocessing

    chosen = [r for r in recs if every or r["failed"]]
    by_index = {int(r["index"]): r for r in chosen}
    from marl_ribppo.rundir import die_with_parent

    with multiprocessing.get_context("fork").Pool(2, initializer=die_with_parent) as pool:
        for index, own, spawned in pool.imap_unordered(
            _judge, [(str(campaign), r) for r in chosen], chunksize=16
        ):
            by_index[index]["own_breaks"] = own
            by_index[index]["spawn_unsafe"] = spawned


def spawned_unsafe(trace: Any) -> bool:
    """Whether the scene began outside the theorem's hypothesis: at the initial state the
    ego is already inside the RSS distance of a vehicle ahead of it in its lane, or inside
    the lateral margin of one alongside (docs/shield.md, section 7)."""
    from marl_ribppo.rss_monitor import LATERAL, LONGITUDINAL, pair_margins

    pm = pair_margins(trace.stacked)
    rear = (pm.kind[0] == LONGITUDINAL) & ~pm.ego_front[0]
    return bool(np.any((rear | (pm.kind[0] == LATERAL)) & (pm.margin[0] < 0.0)))


def uniform_row(
    directory: Path, name: str, again: bool = False, every: bool = False
) -> dict[str, Any] | None:
    campaign = directory / f"uniform_{name}"
    if not (campaign / "evaluations.jsonl").is_file():
        return None
    recs = records(campaign)
    if again or every:
        rejudge(campaign, recs, every)
    failed = [r for r in recs if r["failed"]]
    rules = collections.Counter(str(r["detail"].get("rule")) for r in failed)
    own = [r for r in failed if int(r.get("own_breaks", 0)) > 0]
    spawned = [r for r in failed if r.get("spawn_unsafe")]
    row: dict[str, Any] = {
        "ego": name,
        "evaluations": len(recs),
        "ego_at_fault": len(failed),
        "at_fault_with_own_break": len(own),
        "rate_with_own_break": clopper_pearson(len(own), len(recs)),
        "rate": clopper_pearson(len(failed), len(recs)),
        "rules": dict(rules.most_common()),
        # known only after --rejudge (the records hold no trace)
        "at_fault_spawned_unsafe": len(spawned) if again else None,
        "at_fault_safe_start_no_own_break": (
            sum(1 for r in failed if not r.get("spawn_unsafe") and not r.get("own_breaks"))
            if again
            else None
        ),
        "ego_crashed": sum(bool(r["ego_crashed"]) for r in recs),
        "policy_steps": sum(int(r["steps"]) for r in recs),
        # over every evaluation (as recorded, or recounted by --all)
        "own_breaks": sum(int(r.get("own_breaks", 0)) for r in recs),
        "own_breaks_recounted": every,
    }
    start, end = directory / f"uniform_{name}.start", directory / f"uniform_{name}.end"
    if start.is_file() and end.is_file():
        row["seconds"] = int(end.read_text()) - int(start.read_text())
    return row


def first_failures(directory: Path) -> dict[str, dict[int, int | None]]:
    out: dict[str, dict[int, int | None]] = collections.defaultdict(dict)
    for campaign in sorted(directory.glob("*_run_seed*")):
        match = re.fullmatch(r"(\w+)_run_seed(\d+)", campaign.name)
        if match is None or not (campaign / "evaluations.jsonl").is_file():
            continue
        failing = [int(r["index"]) for r in records(campaign) if r["failed"]]
        out[match.group(1)][int(match.group(2))] = min(failing) + 1 if failing else None
    return dict(out)


def _pct(rate: dict[str, float]) -> str:
    return f"{100 * rate['mean']:.2f}% [{100 * rate['ci_low']:.2f}, {100 * rate['ci_high']:.2f}]"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("directory", type=Path)
    parser.add_argument("--out", type=Path, default=Path("docs/verification/free/tables.json"))
    parser.add_argument(
        "--rejudge",
        action="store_true",
        help="re-run the failing evaluations and count their own breaks with this code's "
        "monitor (for campaigns recorded with an earlier one)",
    )
    parser.add_argument(
        "--all",
        default=None,
        metavar="EGO[,EGO]",
        help="also recount the own breaks of every evaluation of these egos' campaigns "
        "(for the own breaks per 1,000 steps), not only the failing ones",
    )
    args = parser.parse_args(argv)
    from marl_ribppo.config import ConfigError
    from marl_ribppo.rundir import check_output_file, check_outputs_apart, os_error_line

    every = set((args.all or "").split(",")) - {""}
    try:  # before any work: no campaigns, an output that cannot be written or is an input
        if not args.directory.is_dir():
            raise ConfigError(f"{args.directory}: not a directory of campaigns")
        reads = [("campaign file", path) for path in sorted(args.directory.glob("*/*"))]
        check_output_file(args.out, "--out")
        check_outputs_apart([("--out", args.out)], reads)
        rows = [
            row
            for name in EGOS
            if (row := uniform_row(args.directory, name, args.rejudge, name in every)) is not None
        ]
        firsts = first_failures(args.directory)
    except ConfigError as exc:
        print(f"free_tables.py: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a campaign's records unreadable
        print(f"free_tables.py: {os_error_line(exc)}", file=sys.stderr)
        return 2
    print(
        "| ego | evaluations | ego at fault | rate [95% interval] | of which with an own break "
        "| rate [95% interval] | spawned unsafe | neither | rules | wall clock |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for row in rows:
        rate = row["rate"]
        rules = ", ".join(f"`{k}` {v}" for k, v in row["rules"].items())
        clock = f"{row['seconds'] / 60:.1f} min" if "seconds" in row else ""
        own = row["rate_with_own_break"]
        spawned, neither = row["at_fault_spawned_unsafe"], row["at_fault_safe_start_no_own_break"]
        print(
            f"| {row['ego']} | {row['evaluations']:,} | {row['ego_at_fault']} | {_pct(rate)} | "
            f"{row['at_fault_with_own_break']} | {_pct(own)} | {'' if spawned is None else spawned} "
            f"| {'' if neither is None else neither} | {rules} | {clock} |"
        )
    for row in rows:
        per_1000 = 1000.0 * row["own_breaks"] / max(row["policy_steps"], 1)
        how = "recounted" if row["own_breaks_recounted"] else "as recorded"
        print(
            f"{row['ego']}: {row['own_breaks']} own breaks in {row['policy_steps']:,} policy "
            f"steps ({per_1000:.2f} per 1,000, {how})"
        )
    if firsts:
        seeds = sorted({s for by_seed in firsts.values() for s in by_seed})
        print()
        print("| sampler | " + " | ".join(f"seed {s}" for s in seeds) + " | mean |")
        print("|---|" + "---|" * (len(seeds) + 1))
        for sampler, by_seed in sorted(firsts.items()):
            values = [by_seed.get(s) for s in seeds]
            found = [v for v in values if v is not None]
            mean = f"{sum(found) / len(found):.1f}" if len(found) == len(values) else "n/a"
            cells = " | ".join("none" if v is None else str(v) for v in values)
            print(f"| {sampler} | {cells} | {mean} |")
    try:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps({"uniform": rows, "first_failure": firsts}, indent=1) + "\n")
    except OSError as exc:  # a full disk, a directory made read-only meanwhile
        print(f"free_tables.py: {os_error_line(exc)}", file=sys.stderr)
        return 1
    print(f"wrote {args.out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
