"""The paper's reported results (Section VII, Figs. 9 and 11), and a study set beside them.

`PAPER` holds what the paper reports for the `normal` flow, read off its figures and text:
the converged reward (Fig. 9 for the five variants, Fig. 11 for RIBPPO-S against the
baselines; the paper plots the two comparisons from separate runs, so RIBPPO-S has one
value in each), the mean and the variance of the speed, and the collisions per 100
episodes. The paper's PPO baseline of Figs. 10-11 is this project's ``sb3-ppo``;
``ppo`` is the variant of Fig. 9.

`compare_with_paper` writes, for each comparison, a table of the study's means next to the
paper's values and the rankings by the three quantities the paper ranks algorithms by (reward,
mean speed, collisions: higher, higher, lower is better), and says whether each ranking is the
paper's. Equal means (most often 0 collisions) rank as a tie, ``a (0.00) = b (0.00)``: a ranking
that reverses none of the paper's pairs but ties some of them is the paper's order but for those
ties, and one that reverses a pair is not the paper's order. A ranking counts algorithms the
study has results for; the paper's "below 0.04" for RIBPPO-S's collisions is taken as 0.04 in
the ranking. The paper labels its collision figures per 100 episodes; they are shown as printed
(values below 1 read more like a rate per episode), and a ranking does not depend on the unit.
"""

from __future__ import annotations

from typing import Any

VARIANTS = ("ribppo-s", "ppo-s", "bppo", "rppo", "ppo")
"""Fig. 8-9's comparison: RIBPPO-S and its ablations."""
BASELINES = ("ribppo-s", "dqn", "a2c", "ddpg", "sb3-ppo")
"""Fig. 10-11's comparison: RIBPPO-S against the baselines."""

PAPER: dict[str, dict[str, dict[str, float]]] = {
    "variants": {
        "ribppo-s": {"return": 35, "speed": 23, "speed_var": 3, "collisions": 0.04},
        "ppo-s": {"return": 27, "speed": 20, "speed_var": 3, "collisions": 0.1},
        "bppo": {"return": 25, "speed": 17.5, "speed_var": 2.5, "collisions": 0.075},
        "rppo": {"return": 22, "speed": 21.5, "speed_var": 2, "collisions": 0.08},
        "ppo": {"return": 20, "speed": 19, "speed_var": 2, "collisions": 0.06},
    },
    "baselines": {
        "ribppo-s": {"return": 38, "speed": 23, "speed_var": 3, "collisions": 0.04},
        "dqn": {"return": 23, "speed": 22.5, "speed_var": 1.5, "collisions": 0.065},
        "a2c": {"return": 20, "speed": 19, "speed_var": 3, "collisions": 0.045},
        "ddpg": {"return": 18, "speed": 22, "speed_var": 5, "collisions": 0.05},
        "sb3-ppo": {"return": 19, "speed": 20, "speed_var": 3, "collisions": 0.06},
    },
}
"""The paper's values on `normal` by comparison and algorithm (module docstring)."""

QUANTITIES = (
    ("return", "return_raw", "return (raw R_t)", True),
    ("speed", "mean_speed", "mean speed [m/s]", True),
    ("speed_var", "speed_var", "speed variance", None),
    ("collisions", "collisions_per_100_episodes", "collisions / 100 episodes", False),
)
"""(paper key, results.json metric, label, higher is better; None: not ranked)."""

TARGET_SPEED = 23.0
"""RIBPPO-S's mean speed target on `normal` [m/s] (the paper's value)."""


def ranking(values: dict[str, float], higher_is_better: bool) -> list[list[str]]:
    """Algorithms from best to worst, in tiers of equal values (each tier in the given order)."""
    tiers: list[list[str]] = []
    for algo in sorted(values, key=lambda a: -values[a] if higher_is_better else values[a]):
        if tiers and values[tiers[-1][0]] == values[algo]:
            tiers[-1].append(algo)
        else:
            tiers.append([algo])
    return tiers


def order_verdict(ours: dict[str, float], theirs: dict[str, float], higher_is_better: bool) -> str:
    """Whether ``ours`` ranks each pair the way ``theirs`` does (module docstring).

    One of "the paper's order", "the paper's order but for ties (a = b, ...)" and "not the
    paper's order". A pair ``theirs`` ties is not checked.
    """
    sign = 1.0 if higher_is_better else -1.0
    tied = []
    for a in ours:
        for b in ours:
            if sign * (theirs[a] - theirs[b]) <= 0:
                continue  # the paper ranks a above b only where this is positive
            mine = sign * (ours[a] - ours[b])
            if mine < 0:
                return "not the paper's order"
            if mine == 0:
                tied.append(f"{a} = {b}")
    if tied:
        return f"the paper's order but for ties ({', '.join(tied)})"
    return "the paper's order"


def _format_ranking(tiers: list[list[str]], values: dict[str, float], fmt: str) -> str:
    return " > ".join(" = ".join(f"{a} ({values[a]:{fmt}})" for a in tier) for tier in tiers)


def compare_with_paper(results: dict[str, Any], scenario: str = "normal") -> str:
    """Markdown: the study's ``scenario`` results beside `PAPER` (module docstring)."""
    ours_all = results.get(scenario, {})
    lines = [f"## Against the paper ({scenario})", ""]
    if not ours_all:
        return "\n".join([*lines, f"No finished runs on `{scenario}` yet.", ""])
    for comparison, algos in (("variants", VARIANTS), ("baselines", BASELINES)):
        paper = PAPER[comparison]
        present = [a for a in algos if a in ours_all]
        title = "RIBPPO-S and its ablations (Figs. 8-9)"
        if comparison == "baselines":
            title = "RIBPPO-S against the baselines (Figs. 10-11)"
        lines += [f"### {title}", ""]
        if len(present) < 2:
            lines += [f"Fewer than two of {', '.join(algos)} have finished runs.", ""]
            continue
        header = "| algorithm | seeds | " + " | ".join(
            f"{label}: ours | paper" for _, _, label, _ in QUANTITIES
        )
        lines += [header + " |", "|---|---" + "|---|---" * len(QUANTITIES) + "|"]
        for algo in present:
            cells = []
            for key, metric, _, _ in QUANTITIES:
                m = ours_all[algo].get(metric)
                mine = (
                    "-" if m is None else f"{m['mean']:.2f} [{m['ci_low']:.2f}, {m['ci_high']:.2f}]"
                )
                cells.append(f"{mine} | {paper[algo][key]:g}")
            seeds = ours_all[algo]["return_raw"]["seeds"]
            lines.append(f"| {algo} | {seeds} | " + " | ".join(cells) + " |")
        lines.append("")
        for key, metric, label, higher in QUANTITIES:
            if higher is None:
                continue
            ours = {a: float(ours_all[a][metric]["mean"]) for a in present if metric in ours_all[a]}
            theirs = {a: float(paper[a][key]) for a in ours}
            # ours to the table's two decimals, the paper's values as it prints them
            lines += [
                f"- by {label}: ours {_format_ranking(ranking(ours, higher), ours, '.2f')}; "
                f"paper {_format_ranking(ranking(theirs, higher), theirs, 'g')}: "
                f"**{order_verdict(ours, theirs, higher)}**",
            ]
        lines.append("")
    episodes = int(results["study"]["eval_episodes"])
    lines += target_lines(ours_all.get("ribppo-s"), scenario, episodes)
    return "\n".join(lines)


def target_lines(ribppo: dict[str, Any] | None, scenario: str, episodes: int) -> list[str]:
    """Markdown: whether RIBPPO-S's cell of a study's ``results.json`` meets the target (at
    least `TARGET_SPEED` with no collision in any of its seeds' ``episodes``); none without
    a cell."""
    if ribppo is None:
        return []
    speed = ribppo["mean_speed"]
    per_seed = ribppo["collisions_per_100_episodes"]["per_seed"]
    collisions = sum(round(rate * episodes / 100) for rate in per_seed.values())
    total = episodes * len(per_seed)
    met = speed["mean"] >= TARGET_SPEED and collisions == 0
    return [
        f"### The target for RIBPPO-S on `{scenario}`",
        "",
        f"At least {TARGET_SPEED:g} m/s with 0 collisions over every evaluation episode: "
        f"{speed['mean']:.2f} m/s (95% [{speed['ci_low']:.2f}, {speed['ci_high']:.2f}], "
        f"{speed['seeds']} seed{'s' if speed['seeds'] != 1 else ''}), "
        f"{collisions} collision{'s' if collisions != 1 else ''} in {total} episodes: "
        + ("**met**." if met else "**not met**."),
        "",
    ]
