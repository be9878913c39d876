"""The Markdown report of a reproduction (``OUT/report.md``).

:func:`render_report` is a pure function of the collected rows, the claims and some
metadata (so the report generator is tested on fixed fake numbers); :func:`write_outputs`
writes the CSV tables, the figures and the report of a reproduction folder.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.experiment import machine
from jaxmec.experiment.files import atomic_write_text
from jaxmec.experiment.reproduce import claims as cl
from jaxmec.experiment.reproduce.collect import CLAIM_FIELDS, CURVE_FIELDS, EVAL_FIELDS, write_csv
from jaxmec.experiment.reproduce.figures import REFERENCES, all_figures
from jaxmec.experiment.rundir import versions
from jaxmec.experiment.stats import mean_ci
from jaxmec.sim.params import PhysicalParams

_VERDICT_MARK = {
    "holds": "✅ holds",
    "not significant": "➖ not significant",
    "fails": "❌ fails",
    "not assessable": "❔ not assessable",
}


def share_of_oracle_gain(evals: list[dict], map_: str, method: str, n: int) -> dict[str, float] | None:
    """Per replicate ``(MOS - MOS_bs_only) / (MOS_oracle - MOS_bs_only)`` (same episodes), mean +- CI."""

    def by_rep(m: str) -> dict[int, float]:
        return {
            r["replicate"]: r["mean_mos"]
            for r in evals
            if r["map"] == map_ and r["method"] == m and r["num_uavs"] == n and r["reward"] == "mos"
        }

    mine, orc, bso = by_rep(method), by_rep("oracle"), by_rep("bs_only")
    reps = [r for r in sorted(mine) if r in orc and r in bso and orc[r] != bso[r]]
    if len(reps) < 2:
        return None
    return mean_ci([(mine[r] - bso[r]) / (orc[r] - bso[r]) for r in reps])


def _cell(evals: list[dict], map_: str, method: str, n: int, metric: str, digits: int = 3) -> str:
    v = cl.eval_values(evals, map_, method, n, metric)
    v = v[np.isfinite(v)]
    if not v.size:
        return "–"
    return cl.fmt(mean_ci(v), digits) if v.size > 1 else f"{v[0]:.{digits}f}"


def method_table(evals: list[dict], map_: str, n: int) -> list[str]:
    """Markdown table: every method at ``(map, N)``: MOS, offloading, UAVs offloading, oracle share."""
    methods = [
        m
        for m in (*cl.ORDER, *(f"{a}-sampled" for a in cl.ORDER), *REFERENCES, "bs_only")
        if cl.eval_values(evals, map_, m, n).size
    ]
    lines = [
        "| method | mean MOS | offloading rate | UAVs offloading | share of oracle gain |",
        "|---|---|---|---|---|",
    ]
    for m in methods:
        share = share_of_oracle_gain(evals, map_, m, n)
        lines.append(
            f"| {cl.label(m)} | {_cell(evals, map_, m, n, 'mean_mos')} | "
            f"{_cell(evals, map_, m, n, 'offloading_rate')} | {_cell(evals, map_, m, n, 'uavs_offloading', 2)} | "
            f"{cl.fmt(share) if share else '–'} |"
        )
    return lines


def versus_n_table(evals: list[dict], map_: str, counts: list[int], metric: str) -> list[str]:
    """Markdown table: ``metric`` by method (rows) and N (columns)."""
    methods = [
        m for m in (*cl.ORDER, *REFERENCES, "bs_only") if any(cl.eval_values(evals, map_, m, n).size for n in counts)
    ]
    lines = ["| method | " + " | ".join(f"N = {n}" for n in counts) + " |", "|---" * (len(counts) + 1) + "|"]
    for m in methods:
        lines.append(f"| {cl.label(m)} | " + " | ".join(_cell(evals, map_, m, n, metric) for n in counts) + " |")
    return lines


#: What an agent observes in each information case (docs/reproduce.md, :mod:`jaxmec.sim.observation`).
CASE_TEXT = {
    "global": (
        "each agent sees the whole environment: its local window and the pooled global map show every "
        "vehicle, the vehicles with poor QoE and the other UAVs (`env.observe_others = true`)"
    ),
    "local": (
        "an agent sees only itself and what lies within `env_params.sensing_range_m` = {range_m:g} m of it: no "
        "other UAV in its local window or global map, and only the pooled cells whose centre lies within that "
        "range; the other UAVs reach it only through the GAT's messages, so AC (no GAT) knows nothing of "
        "them (`env.observe_others = false`)"
    ),
}
_CAPTIONS = {
    "fig6": "Fig. 6: training return per episode on the grid map",
    "fig7": "Fig. 7: training return per episode on the real-world map",
    "fig8": "Fig. 8: UAVs performing offloading",
    "fig9": "Fig. 9: offloading rate vs N",
    "fig10": "Fig. 10: mean MOS vs N",
    "reward": "Training reward mode (mos vs paper)",
}


def sensing_range_m(profile: Any) -> float:
    """The local case's sensing range (m): the profile's override, else ``PhysicalParams``' default."""
    over = profile.overrides_dict().get("env_params", {})
    return float(over.get("sensing_range_m", PhysicalParams().sensing_range_m))


def case_lines(profile: Any) -> list[str]:
    """The report's bullets naming the information cases, what each agent sees, and which jobs are shared."""
    cases = list(profile.information)
    lines = [f"* Information cases: {', '.join(f'**{c}**' for c in cases)}."]
    lines += [f"  * **{c}**: {CASE_TEXT[c].format(range_m=sensing_range_m(profile))}." for c in cases]
    if len(cases) > 1:
        lines.append(
            "  * Run once and reported in every case: Q-learning (its state is its own lattice cell and it reads "
            "no observation map, so `env.observe_others` changes none of its numbers) and the references (they "
            f"read no observation map; the same episodes as the learners'). The reward-mode comparison runs in "
            f"the {profile.reward_case} case only."
        )
    return lines


def case_section(profile: Any, case: str, evals: list[dict], figures: dict[str, str]) -> list[str]:
    """One information case's figures and tables (``evals``: that case's rows)."""
    counts = sorted({profile.curve_uavs, *profile.uav_counts})
    seen = CASE_TEXT[case].format(range_m=sensing_range_m(profile))
    lines = [f"## {case.capitalize()} information", "", f"In this case {seen}.", ""]
    for fid, rel in figures.items():
        cap = f"{_CAPTIONS.get(fid, fid)} ({case} information)"
        lines += [f"### {cap}", "", f"![{cap}]({rel})", ""]
    for map_ in profile.maps:
        lines += [f"### {case}, {map_}: every method at N = {profile.curve_uavs}", ""]
        lines += method_table(evals, map_, profile.curve_uavs) + [""]
        lines += [f"### {case}, {map_}: mean MOS vs N", ""] + versus_n_table(evals, map_, counts, "mean_mos") + [""]
        lines += [f"### {case}, {map_}: offloading rate vs N", ""]
        lines += versus_n_table(evals, map_, counts, "offloading_rate") + [""]
    return lines


def render_report(
    profile: Any, claims: list[dict], evals: list[dict], figures: dict[str, dict[str, str]], meta: dict[str, Any]
) -> str:
    """The report's Markdown text. ``figures``: ``{case: {id: relative path}}``; ``meta``: command, machine,
    timings; ``claims`` and ``evals`` carry a ``case`` (:func:`jaxmec.experiment.reproduce.claims.case_claims`)."""
    maps = list(profile.maps)
    counts = sorted({profile.curve_uavs, *profile.uav_counts})
    lines = [
        f"# jaxmec reproduction of the paper's Fig. 6-10: profile `{profile.name}`",
        "",
        f"Command: `{meta.get('command', '')}`",
        "",
        f"* Machine: {meta.get('machine', '?')}; load average at the start {meta.get('load_start', '?')}, "
        f"at the end {meta.get('load_end', '?')}.",
        f"* Versions: {meta.get('versions', '?')}.",
        f"* Wall time: {meta.get('wall', '?')}.",
        f"* Budget: {profile.episodes} training episodes per seed"
        + (f" ({profile.qlearning_episodes} for Q-learning, its tuned budget)" if profile.qlearning_episodes else "")
        + f", {profile.num_seeds} seeds per job (vmapped), "
        f"N = {profile.curve_uavs} for the curves, N in {counts} for Fig. 9 / 10, maps {', '.join(maps)}; "
        f"evaluation: deterministic policies on the held-out trace seed, {profile.eval_episodes} episodes per "
        f"replicate (a learner's replicate = one training seed).",
        "* Hyper-parameters: the trainer's defaults (`TrainConfig()`), the same for every job"
        + (f", with {', '.join(f'`{k}={v}`' for k, v in profile.overrides)}" if profile.overrides else "")
        + ".",
        *case_lines(profile),
        "* Every number is a mean ± the 95% Student-t half-width across seeds (replicates); a difference is "
        "Welch's 95% interval, *n.s.* when it contains 0.",
        "",
    ]
    if profile.name == "quick":
        lines += [
            "> **quick profile**: tiny budgets that check the pipeline, not the claims. The numbers below "
            "say nothing about the methods.",
            "",
        ]
    lines += ["## The paper's claims", "", "| claim | case | map | verdict | evidence |", "|---|---|---|---|---|"]
    for c in claims:
        mark = _VERDICT_MARK.get(c["verdict"], c["verdict"])
        lines.append(f"| {c['claim']} | {c.get('case', '')} | {c['map']} | {mark} | {c['evidence']} |")
    lines.append("")
    for case in profile.information:
        lines += case_section(profile, case, cl.of_case(evals, case), figures.get(case, {}))
    lines += [
        "## Notes",
        "",
        "* Methods: `magcdrl` (CNN/dense encoders + GAT actor-critic, PPO), `ac` (the same network without the "
        "GAT), `qlearning` (independent tabular Q-learning, TD errors averaged over the parallel envs), trained "
        "with the dense `mos` reward unless the row says `paper`; references need no training and are "
        "evaluated on the same episodes. Where jaxmec departs from the paper: docs/model.md.",
        "* Share of oracle gain = (MOS − MOS of BS only) / (MOS of the oracle − MOS of BS only), per replicate "
        "on the same episodes.",
        "* Files: `curves.csv` (training curves per case, seed and episode bin), `eval.csv` (every evaluation per "
        "case and replicate), `claims.csv`, `jobs.json` (timings), `runs/` (the run folders: `jaxmec eval --run` "
        "works on each).",
        "",
    ]
    return "\n".join(lines)


def load_average() -> str:
    """``1-min / 5-min / 15-min`` load averages, or ``?``."""
    try:
        return " / ".join(f"{x:.2f}" for x in os.getloadavg())
    except OSError:
        return "?"


def write_outputs(out: Path, profile: Any, curves: list[dict], evals: list[dict], meta: dict[str, Any]) -> Path:
    """Write ``curves.csv``, ``eval.csv``, ``claims.csv``, ``figures/*_<case>.png`` and ``report.md``; returns the
    report."""
    out = Path(out)
    write_csv(out / "curves.csv", curves, CURVE_FIELDS)
    write_csv(out / "eval.csv", evals, EVAL_FIELDS)
    counts = sorted({profile.curve_uavs, *profile.uav_counts})
    cases, maps = list(profile.information), list(profile.maps)
    claims = cl.case_claims(
        curves, evals, cases, maps, profile.curve_uavs, counts, profile.reward_case, list(profile.reward_maps)
    )
    write_csv(out / "claims.csv", claims, CLAIM_FIELDS)
    figs: dict[str, dict[str, str]] = {}
    for case in cases:
        paths = all_figures(
            cl.of_case(curves, case),
            cl.of_case(evals, case),
            maps,
            profile.curve_uavs,
            list(profile.uav_counts),
            list(profile.reward_maps) if case == profile.reward_case else [],
            out / "figures",
            case,
        )
        figs[case] = {k: str(p.relative_to(out)) for k, p in paths.items()}
    meta = {"machine": machine.describe(), "versions": ", ".join(f"{k} {v}" for k, v in versions().items()), **meta}
    atomic_write_text(out / "report.md", render_report(profile, claims, evals, figs, meta))
    return out / "report.md"
