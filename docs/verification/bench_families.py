"""Evaluations to the first counterexample, every sampler beside random, per family, with the
sloped near-miss margin and with the old clearance margin (docs/verification.md,
"Sloped robustness").

Run from the repository root (one family of five seeds at budget 300 takes seconds to an
hour on 2 cores; tailgate is the slow one)::

    nice -n 10 python docs/verification/bench_families.py
    nice -n 10 python docs/verification/bench_families.py --families tailgate --margins sloped

For each margin (``SpecParams.robustness``: ``clearance`` is the robustness before the
sloped margin, ``sloped`` the default) and family it calls
``verification.cli.bench_falsify(families=(family,), seeds=..., budget=..., spec_params=
{"robustness": margin}, throughput_evaluations=0)``, writes the table to
``OUT/{spec}_{shield}_{margin}_{family}.json`` (an existing file is read instead of measured
again, so an interrupted run resumes) and prints every family's table and the summary.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from verification.cli import bench_falsify, bench_samplers, format_falsify_table, parse_families


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--families", default="all", help="comma-separated, or all")
    parser.add_argument("--margins", default="clearance,sloped", help="clearance, sloped or both")
    parser.add_argument("--samplers", default=",".join(bench_samplers()))
    parser.add_argument("--seeds", type=int, default=5, help="seeds 0..N-1 (default: 5)")
    parser.add_argument("--budget", type=int, default=300)
    parser.add_argument("--spec", default="no_collision")
    parser.add_argument("--shield", default="off")
    parser.add_argument("--out", type=Path, default=Path("docs/verification/bench"))
    args = parser.parse_args(argv)
    families = parse_families(args.families)
    margins = [m.strip() for m in args.margins.split(",") if m.strip()]
    samplers = tuple(s.strip() for s in args.samplers.split(",") if s.strip())
    args.out.mkdir(parents=True, exist_ok=True)
    for margin in margins:
        by_family = {}
        table = {}
        for family in families:
            path = args.out / f"{args.spec}_{args.shield}_{margin}_{family}.json"
            if path.exists():
                table = json.loads(path.read_text())
            else:
                start = time.perf_counter()
                table = bench_falsify(
                    families=(family,),
                    spec=args.spec,
                    shield=args.shield,
                    samplers=samplers,
                    seeds=tuple(range(args.seeds)),
                    budget=args.budget,
                    throughput_evaluations=0,
                    spec_params={"robustness": margin},
                )
                table["wall_s"] = time.perf_counter() - start
                path.write_text(json.dumps(table, indent=1) + "\n")
            print(f"[{margin} margin, {family}: {table.get('wall_s', 0.0):.0f} s]", file=sys.stderr)
            by_family[family] = table["by_family"][family]
        table = {**table, "families": list(by_family), "by_family": by_family}
        table["family"] = families[0]
        table["samplers"] = by_family[families[0]]
        print(f"== margin {margin} (spec_params robustness = {margin!r})")
        print(format_falsify_table(table))
    return 0


if __name__ == "__main__":
    sys.exit(main())
