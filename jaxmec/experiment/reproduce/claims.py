"""Statistics and the paper's claims, as pure functions of the collected rows.

Every comparison is between per-seed (per-replicate) values: the mean +- the 95% Student-t
half-width, and for a difference of two methods Welch's interval
``diff +- t_{0.975, df} * sqrt(s_a^2 / n_a + s_b^2 / n_b)`` (Welch-Satterthwaite ``df``).
A difference is *significant* when that interval excludes 0.

Verdicts: ``holds`` (the claimed direction, every step significant), ``fails`` (some step
significantly in the other direction; for saturation: a significant rise with no slowing),
``not significant`` (neither: some step within noise, whichever way its mean points), ``not
assessable`` (the profile lacks the cells, e.g. fewer than 3 UAV counts for saturation).

Claims (the paper's Fig. 6-10, docs/reproduce.md; per information case and map, :func:`case_claims`):

* ``order-reward``: M-AGCDRL > AC > Q-learning in total training reward per episode at
  ``N = curve_uavs`` (the mean return of each seed's last ``tail`` share of episodes);
* ``order-mos``: the same order in evaluated mean MOS (deterministic policies, held-out trace);
* ``offloading-saturates``: M-AGCDRL's offloading rate rises with N (largest vs smallest N,
  significant) and saturates (the gain per added UAV over the last interval is smaller
  than over the first);
* ``mos-rises``: M-AGCDRL's mean MOS rises with N (largest vs smallest significant, no
  significant drop between consecutive N);
* ``reward-mode`` (a question, not a claim): which training reward, ``mos`` or ``paper``,
  gives M-AGCDRL the higher evaluated MOS, and by how much.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxmec.experiment.stats import mean_ci, welch

VERDICTS = ("holds", "not significant", "fails", "not assessable")
ORDER = ("magcdrl", "ac", "qlearning")
LABELS = {
    "magcdrl": "M-AGCDRL",
    "ac": "AC",
    "qlearning": "Q-learning",
    "om-qlearning": "OM Q-learning",
    "random": "random",
    "static": "static",
    "greedy": "greedy",
    "lookahead": "lookahead planner",
    "oracle": "oracle",
    "bs_only": "BS only",
}


def label(method: str) -> str:
    """Display name of a method (``magcdrl-sampled`` -> ``M-AGCDRL (sampled)``)."""
    if method.endswith("-sampled"):
        return f"{LABELS.get(method[:-8], method[:-8])} (sampled)"
    return LABELS.get(method, method)


def eval_values(
    evals: list[dict], map_: str, method: str, n: int, metric: str = "mean_mos", reward: str = "mos"
) -> np.ndarray:
    """Per-replicate values of ``metric`` for ``method`` in the ``(map, N, reward)`` cell."""
    vals = [
        r[metric]
        for r in evals
        if r["map"] == map_ and r["method"] == method and r["num_uavs"] == n and r["reward"] == reward
    ]
    return np.asarray(vals, np.float64)


def final_returns(
    curves: list[dict], map_: str, algo: str, n: int, reward: str = "mos", tail: float = 0.1
) -> np.ndarray:
    """Per seed: mean training return over the last ``tail`` share of the episode bins."""
    rows = [
        r for r in curves if r["map"] == map_ and r["algo"] == algo and r["num_uavs"] == n and r["reward"] == reward
    ]
    out = []
    for seed in sorted({r["seed"] for r in rows}):
        srows = sorted((r for r in rows if r["seed"] == seed), key=lambda r: r["episode"])
        k = max(1, int(round(tail * len(srows))))
        vals = np.asarray([r["episode_return"] for r in srows[-k:]], np.float64)
        vals = vals[np.isfinite(vals)]
        if vals.size:
            out.append(float(vals.mean()))
    return np.asarray(out, np.float64)


def fmt(ci: dict[str, float], digits: int = 3) -> str:
    """``mean +- ci95`` text."""
    return f"{ci['mean']:.{digits}f} ± {ci['ci95']:.{digits}f}"


def _fmt_diff(d: dict[str, float], digits: int = 3) -> str:
    star = "" if d["significant"] else ", n.s."
    return f"{d['diff']:+.{digits}f} ± {d['ci95']:.{digits}f}{star}"


def order_claim(values: dict[str, np.ndarray], order: tuple[str, ...], what: str, digits: int = 3) -> dict[str, Any]:
    """Verdict on ``values[order[0]] > values[order[1]] > ...`` (missing methods: not assessable)."""
    present = [m for m in order if m in values and np.isfinite(values[m]).sum() >= 2]
    parts = [f"{label(m)} {fmt(mean_ci(values[m][np.isfinite(values[m])]), digits)}" for m in present]
    if len(present) < len(order):
        missing = [label(m) for m in order if m not in present]
        return {"verdict": "not assessable", "evidence": f"{what}: no data for {', '.join(missing)}"}
    steps = [welch(values[a], values[b]) for a, b in zip(order, order[1:], strict=False)]
    if any(d["diff"] < 0 and d["significant"] for d in steps):
        verdict = "fails"
    elif all(d["diff"] > 0 and d["significant"] for d in steps):
        verdict = "holds"
    else:  # some step within noise (whichever way its mean points)
        verdict = "not significant"
    diffs = "; ".join(
        f"{label(a)} − {label(b)} = {_fmt_diff(d, digits)}"
        for (a, b), d in zip(zip(order, order[1:], strict=False), steps, strict=True)
    )
    return {"verdict": verdict, "evidence": f"{what}: {', '.join(parts)} ({diffs})"}


def trend_claims(evals: list[dict], map_: str, method: str, counts: list[int]) -> tuple[dict, dict]:
    """``(offloading-saturates, mos-rises)`` verdicts for ``method`` over the UAV ``counts``."""
    ns = [n for n in sorted(counts) if eval_values(evals, map_, method, n, "offloading_rate").size >= 2]
    if len(ns) < 2:
        na = {"verdict": "not assessable", "evidence": f"fewer than 2 UAV counts evaluated for {label(method)}"}
        return na, na
    off = {n: eval_values(evals, map_, method, n, "offloading_rate") for n in ns}
    mos = {n: eval_values(evals, map_, method, n, "mean_mos") for n in ns}
    off_txt = ", ".join(f"N={n}: {fmt(mean_ci(off[n]))}" for n in ns)
    mos_txt = ", ".join(f"N={n}: {fmt(mean_ci(mos[n]))}" for n in ns)
    rise = welch(off[ns[-1]], off[ns[0]])
    if len(ns) < 3:
        sat = {"verdict": "not assessable", "evidence": f"offloading rate {off_txt}; saturation needs >= 3 UAV counts"}
    else:
        m = {n: float(off[n].mean()) for n in ns}
        first = (m[ns[1]] - m[ns[0]]) / (ns[1] - ns[0])
        last = (m[ns[-1]] - m[ns[-2]]) / (ns[-1] - ns[-2])
        rises = rise["diff"] > 0 and rise["significant"]
        saturates = last < first
        if rises and saturates:
            verdict = "holds"
        elif (rise["diff"] < 0 and rise["significant"]) or (rises and not saturates):
            verdict = "fails"
        else:
            verdict = "not significant"
        sat = {
            "verdict": verdict,
            "evidence": (
                f"offloading rate {off_txt}; N={ns[-1]} − N={ns[0]} = {_fmt_diff(rise)}; gain per "
                f"added UAV {first:+.4f} (N {ns[0]}→{ns[1]}) vs {last:+.4f} (N {ns[-2]}→{ns[-1]})"
            ),
        }
    up = welch(mos[ns[-1]], mos[ns[0]])
    drops = [
        (a, b)
        for a, b in zip(ns, ns[1:], strict=False)
        if (d := welch(mos[b], mos[a]))["diff"] < 0 and d["significant"]
    ]
    if up["diff"] > 0 and up["significant"] and not drops:
        verdict = "holds"
    elif drops or (up["diff"] < 0 and up["significant"]):
        verdict = "fails"
    else:
        verdict = "not significant"
    drop_txt = f"; significant drops: {', '.join(f'N {a}→{b}' for a, b in drops)}" if drops else ""
    rises_claim = {
        "verdict": verdict,
        "evidence": f"mean MOS {mos_txt}; N={ns[-1]} − N={ns[0]} = {_fmt_diff(up)}{drop_txt}",
    }
    return sat, rises_claim


def reward_mode_answer(evals: list[dict], map_: str, n: int) -> dict[str, Any]:
    """Which training reward gives M-AGCDRL the higher evaluated MOS (``mos`` vs ``paper``)."""
    a = eval_values(evals, map_, "magcdrl", n, reward="mos")
    b = eval_values(evals, map_, "magcdrl", n, reward="paper")
    if a.size < 2 or b.size < 2:
        return {"verdict": "not assessable", "evidence": "needs M-AGCDRL trained with both rewards"}
    d = welch(a, b)
    if not d["significant"]:
        verdict = "no significant difference"
    else:
        verdict = "mos learns better" if d["diff"] > 0 else "paper learns better"
    return {
        "verdict": verdict,
        "evidence": (
            f"evaluated mean MOS: reward mos {fmt(mean_ci(a))}, reward paper {fmt(mean_ci(b))}; "
            f"mos − paper = {_fmt_diff(d)}"
        ),
    }


def all_claims(
    curves: list[dict],
    evals: list[dict],
    maps: list[str],
    curve_uavs: int,
    counts: list[int],
    order: tuple[str, ...] = ORDER,
    reward_maps: list[str] | None = None,
) -> list[dict[str, Any]]:
    """Every claim for every map: rows ``{id, map, claim, verdict, evidence}`` (``reward-mode`` only on
    ``reward_maps``, every map when None)."""
    out: list[dict[str, Any]] = []
    names = " > ".join(label(m) for m in order)
    for map_ in maps:
        ret = {m: final_returns(curves, map_, m, curve_uavs) for m in order}
        c = order_claim({m: v for m, v in ret.items() if v.size}, order, "final training return per episode", 2)
        out.append({"id": "order-reward", "map": map_, "claim": f"{names} in total reward (N = {curve_uavs})", **c})
        mos = {m: eval_values(evals, map_, m, curve_uavs) for m in order}
        c = order_claim({m: v for m, v in mos.items() if v.size}, order, "evaluated mean MOS")
        out.append({"id": "order-mos", "map": map_, "claim": f"{names} in mean MOS (N = {curve_uavs})", **c})
        sat, rises = trend_claims(evals, map_, "magcdrl", counts)
        out.append(
            {
                "id": "offloading-saturates",
                "map": map_,
                "claim": "offloading rises, then saturates, as N grows (M-AGCDRL)",
                **sat,
            }
        )
        out.append({"id": "mos-rises", "map": map_, "claim": "mean MOS rises with N (M-AGCDRL)", **rises})
        if reward_maps is not None and map_ not in reward_maps:
            continue
        out.append(
            {
                "id": "reward-mode",
                "map": map_,
                "claim": f"training reward: mos vs paper (M-AGCDRL, N = {curve_uavs})",
                **reward_mode_answer(evals, map_, curve_uavs),
            }
        )
    return out


def of_case(rows: list[dict], case: str) -> list[dict]:
    """The rows of one information case (``row["case"]``)."""
    return [r for r in rows if r.get("case") == case]


def case_claims(
    curves: list[dict],
    evals: list[dict],
    cases: list[str],
    maps: list[str],
    curve_uavs: int,
    counts: list[int],
    reward_case: str | None = None,
    reward_maps: list[str] | None = None,
) -> list[dict[str, Any]]:
    """:func:`all_claims` on each information case's rows: rows ``{id, case, map, claim, verdict, evidence}``.

    ``reward-mode`` only in ``reward_case`` (on ``reward_maps``), the one case with the reward jobs.
    """
    out: list[dict[str, Any]] = []
    for case in cases:
        rmaps = (reward_maps if reward_maps is not None else maps) if case == reward_case else []
        rows = all_claims(of_case(curves, case), of_case(evals, case), maps, curve_uavs, counts, reward_maps=rmaps)
        out += [{"case": case, **c} for c in rows]
    return out
