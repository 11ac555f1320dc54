"""The cut-out scene as a regression file: a point of the free family, the ego's actions recorded.

    python docs/verification/cut_out.py EGO OUT.json

Places the HDVs of scenarios/cut_out.toml as a point of the ``free`` family over
tests/verification/cut_out/base.toml (the same road and ego, no HDVs): the leader 30.15 m
ahead at 24.07 m/s, IDLE for 3 policy steps and then LANE_RIGHT; a vehicle at 0.16 m/s
103.93 m ahead in the ego's lane (the box widened to 100 m ahead, ``gap_ahead``); one
vehicle 18.24 m behind in the left lane; the episode the family's 10 s. EGO (a run
directory, e.g. the README's ``runs/main``) drives it on the numpy simulator with the shield
on; its proposed and executed meta-actions are stored, so that the file replays as the
``recorded`` ego without the checkpoint (verification.replay). Prints the verdict and
writes OUT.json, which tests/verification/test_verif_cut_out.py replays. docs/verification.md,
"The cut-out regression", shows what it printed.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from marl_ribppo.vehicle import DEFAULT_LENGTH
from verification.evaluate import evaluate_trace, make_request, trace_of
from verification.families import FreeParams, encode_free, free_family
from verification.replay import counterexample_record, write_counterexample
from verification.specs import SpecParams

ROOT = Path(__file__).resolve().parents[2]
BASE = ROOT / "tests" / "verification" / "cut_out" / "base.toml"
LENGTH = DEFAULT_LENGTH  # [m] every vehicle's length
MIN_GAP = FreeParams().min_gap  # [m] the free family's spawn clearance
PARAMS = {"gap_ahead": 100.0}
"""The stopped vehicle is 104 m ahead, beyond the default box's 80 m."""


def gap(offset: float) -> float:
    """The free family's signed gap of a centre offset from the ego's centre."""
    reach = abs(offset) - LENGTH - MIN_GAP
    return reach if offset >= 0 else -reach


SCENE = {
    "slots": [
        {"lane": 1, "gap": gap(30.15), "speed": 24.07, "actions": ["IDLE"] * 3 + ["LANE_RIGHT"]},
        {"lane": 1, "gap": gap(103.93), "speed": 0.16},
        {"lane": 0, "gap": gap(-18.24), "speed": 24.07},
    ]
}


def main(argv: list[str]) -> None:
    ego, out = argv[0], Path(argv[1])
    family = free_family(PARAMS)
    from verification.evaluate import resolve_base

    point = encode_free(SCENE, resolve_base(str(BASE), family), PARAMS)
    request = make_request(family, point, scenario=str(BASE), ego=ego, simulator="numpy")
    trace, _ = trace_of(request)
    evaluation = evaluate_trace(trace, request.spec, SpecParams.from_dict(request.spec_params))
    recorded = dataclasses.replace(
        request,
        ego="recorded",
        ego_actions={"proposed": list(trace.proposed), "executed": list(trace.executed)},
    )
    replayed, _ = trace_of(recorded)
    again = evaluate_trace(replayed, request.spec, SpecParams.from_dict(request.spec_params))
    if again.trace_hash != evaluation.trace_hash:
        raise SystemExit("the recorded ego does not reproduce the run ego's episode")
    record = counterexample_record(
        recorded,
        again,
        scenario_name="cut_out_base",
        family="free",
        shield="on",
        parameters=point,
        campaign={"source": "docs/verification/cut_out.py", "ego": Path(ego).name},
        family_params=PARAMS,
    )
    write_counterexample(out, record)
    detail = again.detail
    print(
        f"{ego}: robustness {again.robustness:.3f}, rule {detail.get('rule')}, "
        f"margin {detail.get('margin')}, steps {again.steps}, own breaks {again.own_breaks}"
    )
    steps = zip(trace.proposed, trace.executed, trace.shield_reason, strict=True)
    for k, (p, e, reason) in enumerate(steps):
        st = trace.states[k]
        print(f"t={st.time:4.1f}s v={st.vx[0]:5.2f} proposed {p} executed {e} ({reason})")
    print(f"wrote {out}")


if __name__ == "__main__":
    main(sys.argv[1:])
