"""Failure-rate estimates, plots, and the campaign's ``report.md``.

Failure rate of the family's box (the probability that a uniformly drawn point fails):

- ``random`` / ``sobol``: failures / evaluations with the exact Clopper-Pearson interval
  (for Sobol' points the interval is the i.i.d. one, conservative for a low-discrepancy
  design);
- ``cem``: the importance-sampling estimate ``(1/N) sum_i w_i 1[r_i < 0]`` with
  ``w_i = 1 / q_g(u_i)`` (uniform over the proposal density of the point's generation),
  with a normal 95% interval from the weighted indicators' standard error (without any
  failure: ``[0, 1 - 0.025^(1/ESS)]``, the exact upper end for no failure in the effective
  sample size ``ESS = (sum w)^2 / sum w^2``, a heuristic);
- the optimisers (``annealing``, ``hypothesis``, ``bayes``, ``cvxpy``) are no sampling design: no
  estimate, only the counts.

matplotlib is imported inside the plotting functions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from marl_ribppo.intervals import clopper_pearson
from verification.trace import Trace

Z95 = 1.959963984540054


def importance_estimate(failed: Sequence[bool], log_weights: Sequence[float]) -> dict[str, float]:
    """Importance-sampling failure rate with a normal 95% interval."""
    f = np.asarray(failed, dtype=np.float64)
    w = np.exp(np.asarray(log_weights, dtype=np.float64))
    n = f.size
    if n < 1:
        return {"mean": math.nan, "ci_low": 0.0, "ci_high": 1.0}
    terms = w * f
    mean = float(terms.mean())
    se = float(terms.std(ddof=1) / math.sqrt(n)) if n > 1 else math.inf
    ess = float(w.sum() ** 2 / max((w * w).sum(), 1e-300))
    high = min(1.0, mean + Z95 * se)
    if not f.any():
        # No failure: the normal interval collapses to a point; use the exact
        # Clopper-Pearson upper end of 0 failures in the effective sample size instead.
        high = 1.0 - 0.025 ** (1.0 / max(ess, 1.0))
    return {
        "mean": mean,
        "ci_low": max(0.0, mean - Z95 * se),
        "ci_high": high,
        "effective_samples": ess,
    }


def failure_rate(sampler: str, records: Sequence[Mapping[str, Any]]) -> dict[str, Any] | None:
    """The failure-rate estimate the sampler supports (module docstring), or None."""
    from verification.samplers import sampler_class

    cls = sampler_class(sampler)
    failed = [bool(r["failed"]) for r in records]
    if cls.uniform:
        return {"method": "clopper-pearson", **clopper_pearson(sum(failed), len(failed))}
    if cls.importance_weighted:
        lw = [float(r.get("log_weight") or 0.0) for r in records]
        return {"method": "importance-sampling", **importance_estimate(failed, lw)}
    return None


def own_breaks(records: Sequence[Mapping[str, Any]]) -> tuple[int, int]:
    """The ego's own breaks of the RSS invariant and the policy steps, over ``records``
    (records written before the monitor count no break)."""
    steps = sum(int(r["steps"]) for r in records)
    return sum(int(r.get("own_breaks", 0)) for r in records), steps


def own_break_rate(records: Sequence[Mapping[str, Any]]) -> float:
    """Own breaks of the RSS invariant per 1,000 policy steps (NaN without steps), the
    denominator of `InvariantResult.own_breaks_per_1000_steps` and of ``evaluate``."""
    breaks, steps = own_breaks(records)
    return 1000.0 * breaks / steps if steps else math.nan


def plot_robustness(records: Sequence[Mapping[str, Any]], out: Path, title: str = "") -> Path:
    """Robustness of every evaluation in order, failures in red, with the running minimum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    r = np.array([float(rec["robustness"]) for rec in records])
    idx = np.arange(r.size)
    fig, ax = plt.subplots(figsize=(7.5, 3.2), constrained_layout=True)
    ok = r >= 0
    ax.scatter(idx[ok], r[ok], s=9, color="tab:blue", label="satisfied")
    ax.scatter(idx[~ok], r[~ok], s=14, color="tab:red", label="counterexample")
    if r.size:
        ax.plot(idx, np.minimum.accumulate(r), color="black", lw=1.0, label="running minimum")
    ax.axhline(0.0, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("evaluation")
    ax.set_ylabel("robustness")
    ax.set_title(title or "robustness over evaluations")
    ax.legend(loc="upper right", fontsize=8)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


ADVERSARY_COLORS = ("tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:olive")
EGO_COLOR, OTHER_COLOR = "tab:orange", "tab:blue"


def trace_legend(trace: Trace) -> list[tuple[str, str]]:
    """(label, colour) of each kind of vehicle `plot_trace` draws, in legend order: the ego,
    each adversary by its HDV index (``hdv[i]`` is trace row ``i + 1``), the other HDVs
    when there are any, and the collision when the trace ends in one."""
    n = trace.stacked.x.shape[1]
    entries = [("ego", EGO_COLOR)]
    for k, row in enumerate(trace.adversaries):
        entries.append((f"adversary hdv[{row - 1}]", ADVERSARY_COLORS[k % len(ADVERSARY_COLORS)]))
    if n - 1 > len(trace.adversaries):
        entries.append(("other HDVs", OTHER_COLOR))
    if bool(trace.stacked.crashed.any()):
        entries.append(("collision (crashed bodies outlined black)", "black"))
    return entries


def _row_colors(trace: Trace, n: int) -> list[str]:
    colors = [EGO_COLOR] + [OTHER_COLOR] * (n - 1)
    for k, row in enumerate(trace.adversaries):
        if 0 < row < n:
            colors[row] = ADVERSARY_COLORS[k % len(ADVERSARY_COLORS)]
    return colors


def plot_trace(trace: Trace, out: Path, title: str = "") -> Path:
    """Top-down view of a trace: every vehicle's path, boxes every 2 s and at the end.

    The ego is orange and labelled, each adversary has its own colour and its HDV index,
    other HDVs are blue (`trace_legend`); the last state (the crash, for a counterexample
    that ends in one) is drawn opaque, crashed bodies are outlined black and the first
    collision is marked with a star between the bodies involved.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch, Rectangle

    st = trace.stacked
    n = st.x.shape[1]
    colors = _row_colors(trace, n)
    state0 = trace.states[0]
    lanes, width = state0.lane_count, state0.lane_width
    fig, ax = plt.subplots(figsize=(11.0, 3.2), constrained_layout=True)
    x_lo, x_hi = float(st.x.min()) - 10.0, float(st.x.max()) + 10.0
    for i in range(lanes + 1):
        y = (i - 0.5) * width
        ax.plot(
            [x_lo, x_hi],
            [y, y],
            color="grey",
            lw=1.2 if i in (0, lanes) else 0.6,
            ls="-" if i in (0, lanes) else "--",
        )
    every = max(1, round(2.0 / trace.policy_period))
    snapshots = sorted(set(range(0, trace.steps + 1, every)) | {trace.steps})
    for row in range(n):
        ax.plot(st.x[:, row], st.y[:, row], color=colors[row], lw=1.0, alpha=0.8)
        for k in snapshots:
            last = k == trace.steps
            ax.add_patch(
                Rectangle(
                    (st.x[k, row] - 0.5 * st.length[k, row], st.y[k, row] - 0.5 * st.width[k, row]),
                    st.length[k, row],
                    st.width[k, row],
                    angle=float(np.degrees(st.heading[k, row])),
                    rotation_point="center",
                    facecolor=colors[row],
                    edgecolor="black" if st.crashed[k, row] else colors[row],
                    alpha=1.0 if last else 0.25,
                    lw=1.5 if st.crashed[k, row] else 0.5,
                )
            )
    labels = {0: "ego", **{row: f"hdv[{row - 1}]" for row in trace.adversaries if 0 < row < n}}
    for row, text in labels.items():
        k = trace.steps
        below = row == 0  # the ego's label under its box, the adversaries' above theirs
        ax.annotate(
            text,
            (st.x[k, row], st.y[k, row] + (0.5 if below else -0.5) * st.width[k, row]),
            xytext=(0, -3 if below else 3),
            textcoords="offset points",
            ha="center",
            va="top" if below else "bottom",
            fontsize=7,
            color=colors[row],
            fontweight="bold",
        )
    crashed = np.flatnonzero(st.crashed.any(axis=1))
    if crashed.size:
        k = int(crashed[0])
        rows = np.flatnonzero(st.crashed[k])
        ax.plot(
            float(st.x[k, rows].mean()),
            float(st.y[k, rows].mean()),
            marker="*",
            markersize=14,
            color="black",
            zorder=5,
        )
    handles: list[Any] = []
    for label, color in trace_legend(trace):
        if label.startswith("collision"):
            handles.append(
                Line2D([], [], marker="*", color="black", ls="", markersize=10, label=label)
            )
        else:
            handles.append(Patch(facecolor=color, edgecolor=color, label=label))
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize=7)
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim((lanes - 0.5) * width + 0.5, -0.5 * width - 0.5)  # lane 0 on top, as rendered
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or "trace", fontsize=9)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def _fmt_rate(rate: Mapping[str, Any] | None) -> str:
    if rate is None:
        return "no estimate (the sampler is an optimiser, not a sampling design)"
    return (
        f"{rate['mean']:.4f} (95% interval [{rate['ci_low']:.4f}, {rate['ci_high']:.4f}], "
        f"{rate['method']})"
    )


def write_report(
    out: Path,
    config: Mapping[str, Any],
    records: Sequence[Mapping[str, Any]],
    counterexamples: Sequence[Mapping[str, Any]],
    rate: Mapping[str, Any] | None,
    scenes: Mapping[str, Path],
    rerun: Sequence[Mapping[str, Any]] | None = None,
) -> Path:
    """``report.md`` in ``out``: configuration, outcome, failure rate, plots, counterexamples.

    ``rerun`` (a campaign on the numpy simulator) adds each counterexample's verdict on
    highway-env (`verification.campaign.rerun_on_reference`)."""
    robustness_png = plot_robustness(
        records,
        out / "robustness.png",
        f"{config['family']} / {config['sampler']} / shield {config['shield']} / {config['spec']}",
    )
    failures = [r for r in records if r["failed"]]
    first = min((int(r["index"]) for r in failures), default=None)
    lines = [
        f"# Falsification campaign: {config['family']} on {config.get('scenario') or 'its base scenario'}",
        "",
        "| setting | value |",
        "|---|---|",
    ]
    for key in ("family", "scenario", "sampler", "budget", "seed", "spec", "shield", "ego"):
        lines.append(f"| {key} | `{config.get(key)}` |")
    lines.append(f"| simulator | `{config.get('simulator') or 'highway'}` |")
    lines += [
        "",
        "## Outcome",
        "",
        f"- evaluations: {len(records)} of a budget of {config['budget']}",
        f"- failing evaluations: {len(failures)}",
        f"- first counterexample at evaluation: {first if first is not None else 'none'}",
        f"- lowest robustness: {min((float(r['robustness']) for r in records), default=math.nan):.4f}",
        f"- failure rate of the box: {_fmt_rate(rate)}",
    ]
    breaks, steps = own_breaks(records)
    if steps:
        lines.append(
            f"- own breaks of the RSS invariant: {breaks} in {steps} policy steps "
            f"({1000.0 * breaks / steps:.2f} per 1,000; `rss_invariant`)"
        )
    on_highway = {str(r["file"]): r for r in rerun or ()}
    if rerun is not None:
        failing = sum(1 for r in rerun if not r["highway_satisfied"])
        same = sum(1 for r in rerun if r["same_trace"])
        lines.append(
            f"- re-run on highway-env: {failing} of {len(rerun)} counterexamples fail there "
            f"too, {same} of {len(rerun)} with the same trace hash (`highway_rerun.json`)"
        )
    lines += ["", f"![robustness over evaluations]({robustness_png.name})", ""]
    if counterexamples:
        extra = " highway-env |" if on_highway else ""
        lines += [
            "## Counterexamples",
            "",
            f"| file | robustness |{extra} what | replay |",
            "|---|---|" + ("---|" if on_highway else "") + "---|---|",
        ]
        for cx in counterexamples:
            what = cx["parameters"] if cx["parameters"] is not None else "command sequence"
            if cx.get("summary"):
                what = cx["summary"]
            elif isinstance(what, dict):
                what = ", ".join(f"{k} {v:.3g}" for k, v in what.items())
            detail = cx.get("detail", {})
            rule = detail.get("rule") or detail.get("kind") or ""
            verdict = ""
            if on_highway:
                r = on_highway.get(str(cx["file"]))
                verdict = (
                    " - |"
                    if r is None
                    else f" {r['highway_robustness']:.4f} "
                    f"({'holds' if r['highway_satisfied'] else 'fails'}) |"
                )
            lines.append(
                f"| `{cx['file']}` | {cx['robustness']:.4f} |{verdict} {what} {rule} | "
                f"`python -m verification replay {cx['file']}` |"
            )
        lines.append("")
        for name, png in scenes.items():
            lines += [f"### {name}", "", f"![{name}]({png.relative_to(out).as_posix()})", ""]
    else:
        lines += ["No counterexample within the budget.", ""]
    path = out / "report.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path
