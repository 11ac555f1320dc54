"""What the `no_mover` verdicts of a campaign are made of (docs/verification.md, "Why
`free` stays above zero: the lateral rules").

    python docs/verification/no_mover.py CAMPAIGN [--json OUT]

CAMPAIGN is a `marl-ribppo falsify` directory; the ego-at-fault evaluations are re-run from
its records (`verification.campaign.recorded_trace`: each must replay to its recorded trace
hash) and every one the rules decided
by `no_mover` (a lateral contact with neither vehicle moving towards the other at the
impact, so both, hence the ego, are responsible) is sorted by what the partner did before
the impact, with ``side`` the side of the ego the partner was on *before its move began*:

- ``crossed``: the partner moved towards the ego faster than the rules' ``lateral_speed``
  and carried on past the ego's centre line; at the impact it was moving away from the side
  it is then on, so the rules, which take the side at the impact, see no mover;
- ``stopped``: it moved towards the ego faster than ``lateral_speed``, its body entered the
  ego's path, and its lateral speed fell below ``lateral_speed`` (or turned) before the
  impact;
- ``creep``: its body entered the ego's path while its lateral speed towards the ego stayed
  at or below ``lateral_speed`` (a turned heading, a slow drift);
- ``already``: its body was in the ego's path when the window began (a vehicle behind in
  the ego's lane that swerves out and clips it, for instance);
- ``other``: none of these.

For each it also says whether the ego moved towards the partner (its lateral speed towards
it above ``lateral_speed`` within the rules' ``lookback``), and whether the partner's body
entered the ego's path closer than the ego's fail-safe distance ``D(v_ego, v_partner)``
(docs/shield.md, section 7): from there no braking of the ego avoids the contact.
Nothing here changes the rules; the script reads them.
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np

KINDS = ("crossed", "stopped", "creep", "already", "other")
CAMPAIGN_FILES = ("campaign.json", "evaluations.jsonl")
"""What the script reads of a campaign directory (``--json`` may be neither)."""


def classify(trace: Any, partner: int, crash_step: int) -> dict[str, Any]:
    """The partner's lateral history before a lateral contact (see the module docstring)."""
    from marl_ribppo.responsibility import ResponsibilityParams
    from marl_ribppo.safety import SafetyModel

    rp = ResponsibilityParams()
    st = trace.stacked
    dt = trace.policy_period
    k, j = crash_step, partner
    w0 = max(0, k - round(rp.lookback / dt))  # the rules' window
    hx, hy = st.extents()
    rel = st.y[w0 : k + 1, j] - st.y[w0 : k + 1, 0]
    side = float(np.sign(rel[0]) or 1.0)  # partner's side of the ego before the window
    towards = -side * st.vy[w0 : k + 1, j]  # > 0: the partner moves towards the ego
    ego_towards = side * st.vy[w0 : k + 1, 0]  # > 0: the ego moves towards the partner
    in_path = np.abs(rel) < hy[w0 : k + 1, j] + hy[w0 : k + 1, 0]
    entry = w0 + int(np.argmax(in_path)) if in_path.any() else k
    moved = bool(np.any(towards > rp.lateral_speed))
    crossed = bool(np.any(np.sign(rel) == -side))
    if in_path[0]:
        kind = "already"
    elif moved and crossed:
        kind = "crossed"
    elif moved and in_path.any():
        kind = "stopped"
    elif in_path.any():
        kind = "creep"
    else:
        kind = "other"
    gap = float(st.x[entry, j] - st.x[entry, 0] - hx[entry, j] - hx[entry, 0])
    fail_safe = float(SafetyModel().fail_safe_gap(st.vx[entry, 0], st.vx[entry, j]))
    return {
        "kind": kind,
        "ego_moved_towards": bool(np.any(ego_towards > rp.lateral_speed)),
        "partner_ahead_at_entry": bool(st.x[entry, j] > st.x[entry, 0]),
        "entry_gap": round(gap, 3),
        "fail_safe_gap": round(fail_safe, 3),
        "inside_fail_safe": bool(st.x[entry, j] > st.x[entry, 0] and gap < fail_safe),
        "ego_speed_at_entry": round(float(st.vx[entry, 0]), 3),
        "partner_speed_at_entry": round(float(st.vx[entry, j]), 3),
        "partner_max_lateral_speed_towards": round(float(towards.max()), 3),
    }


def failures(campaign: Path) -> list[dict[str, Any]]:
    """The ego-at-fault evaluations of ``campaign``, each re-run and classified."""
    from verification.campaign import recorded_trace, saved_config

    config = saved_config(campaign)
    lines = (campaign / "evaluations.jsonl").read_text().splitlines()
    out = []
    for rec in (json.loads(line) for line in lines if line.strip()):
        if not rec["failed"]:
            continue
        detail = rec["detail"]
        row = {"index": rec["index"], "rule": detail.get("rule")}
        if detail.get("rule") == "no_mover":
            trace = recorded_trace(campaign, rec, config)
            row |= classify(trace, int(detail["partner_row"]), int(detail["crash_step"]))
        out.append(row)
    return out


def table(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Counts per kind (markdown-ready)."""
    nm = [r for r in rows if r["rule"] == "no_mover"]
    per_kind = {}
    for kind in KINDS:
        these = [r for r in nm if r["kind"] == kind]
        per_kind[kind] = {
            "count": len(these),
            "ego_moved_towards": sum(r["ego_moved_towards"] for r in these),
            "inside_fail_safe_at_entry": sum(r["inside_fail_safe"] for r in these),
            "partner_behind_at_entry": sum(not r["partner_ahead_at_entry"] for r in these),
        }
    return {
        "ego_at_fault": len(rows),
        "rules": dict(collections.Counter(str(r["rule"]) for r in rows).most_common()),
        "no_mover": per_kind,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("campaign", type=Path)
    parser.add_argument("--json", type=Path, default=None, help="write the rows and table")
    args = parser.parse_args(argv)
    from marl_ribppo.config import ConfigError
    from marl_ribppo.rundir import check_output_file, check_outputs_apart, os_error_line

    reads = [(f"campaign's {name}", args.campaign / name) for name in CAMPAIGN_FILES]
    try:  # before any work: an output that cannot be written, or that is an input
        check_output_file(args.json, "--json")
        check_outputs_apart([("--json", args.json)], reads)
        rows = failures(args.campaign)
    except ConfigError as exc:
        print(f"no_mover.py: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a campaign directory without its files, unreadable
        print(f"no_mover.py: {os_error_line(exc)}", file=sys.stderr)
        return 2
    summary = table(rows)
    print(f"{args.campaign}: {summary['ego_at_fault']} ego-at-fault, rules {summary['rules']}")
    print("| no_mover kind | count | ego moved towards | inside D at entry | from behind |")
    print("|---|---|---|---|---|")
    for kind, c in summary["no_mover"].items():
        print(
            f"| {kind} | {c['count']} | {c['ego_moved_towards']} | "
            f"{c['inside_fail_safe_at_entry']} | {c['partner_behind_at_entry']} |"
        )
    if args.json is not None:
        try:
            args.json.write_text(json.dumps({"table": summary, "rows": rows}, indent=1) + "\n")
        except OSError as exc:  # a full disk, a directory made read-only meanwhile
            print(f"no_mover.py: {os_error_line(exc)}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
