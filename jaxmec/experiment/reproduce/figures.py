"""PNG figures of a reproduction (matplotlib, Agg backend): the paper's Fig. 6-10.

Every figure shows means across seeds (replicates) with shaded (or error-bar) 95%
Student-t confidence intervals; axes carry units. Functions take the collected rows
(:mod:`jaxmec.reproduce.collect`) and return the written paths.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot
import numpy as np

from jaxmec.experiment.reproduce.claims import ORDER, eval_values, label
from jaxmec.experiment.stats import mean_ci

REFERENCES = ("random", "static", "greedy", "lookahead", "oracle")
_STYLE = {
    "magcdrl": dict(color="C0", marker="o"),
    "ac": dict(color="C1", marker="s"),
    "qlearning": dict(color="C2", marker="^"),
    "random": dict(color="0.55", marker="x", ls=":"),
    "static": dict(color="C5", marker="v", ls=":"),
    "greedy": dict(color="C4", marker="D", ls=":"),
    "lookahead": dict(color="0.3", marker="+", ls="-."),
    "oracle": dict(color="k", marker="*", ls="--"),
    "bs_only": dict(color="C3", ls="--"),
}
_UNITS = {
    "mean_mos": "mean MOS (1 to 4.5)",
    "offloading_rate": "offloading rate (share of vehicles served by a UAV)",
    "uavs_offloading": "UAVs performing offloading (count)",
}


def _plt() -> Any:
    """``matplotlib.pyplot`` with the non-interactive Agg backend (figures are written, never shown)."""
    matplotlib.use("Agg")
    return matplotlib.pyplot


def _agg(values: np.ndarray) -> tuple[float, float]:
    v = np.asarray(values, np.float64)
    v = v[np.isfinite(v)]
    if not v.size:
        return float("nan"), float("nan")
    c = mean_ci(v)
    return c["mean"], (c["ci95"] if np.isfinite(c["ci95"]) else 0.0)


def curve_figure(
    curves: list[dict], map_: str, n: int, path: Path, title: str, methods: tuple[str, ...] = ORDER, reward: str = "mos"
) -> Path:
    """Training return per episode vs episode (Fig. 6 / 7) for one map."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(7, 4.2))
    for m in methods:
        rows = [
            r for r in curves if r["map"] == map_ and r["algo"] == m and r["num_uavs"] == n and r["reward"] == reward
        ]
        if not rows:
            continue
        bins = sorted({r["bin"] for r in rows})
        x, mu, ci = [], [], []
        for b in bins:
            sel = [r for r in rows if r["bin"] == b]
            x.append(np.mean([r["episode"] for r in sel]))
            a, c = _agg(np.array([r["episode_return"] for r in sel]))
            mu.append(a)
            ci.append(c)
        mu_a, ci_a = np.asarray(mu), np.asarray(ci)
        st = _STYLE.get(m, {})
        ax.plot(x, mu_a, color=st.get("color"), label=label(m))
        ax.fill_between(x, mu_a - ci_a, mu_a + ci_a, color=st.get("color"), alpha=0.2, linewidth=0)
    ax.set_xlabel("training episode (per seed; 1 episode = T slots)")
    ax.set_ylabel("total reward per episode (sum of slot rewards)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _methods_in(evals: list[dict], map_: str) -> list[str]:
    present = {r["method"] for r in evals if r["map"] == map_}
    return [m for m in (*ORDER, *REFERENCES) if m in present]


def bars_figure(evals: list[dict], maps: list[str], n: int, metric: str, path: Path, title: str) -> Path:
    """Grouped bars of ``metric`` by method at ``N = n`` (Fig. 8: UAVs performing offloading)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(maps), figsize=(5.5 * len(maps), 4.2), squeeze=False)
    for ax, map_ in zip(axes[0], maps, strict=True):
        methods = _methods_in(evals, map_)
        stats = [_agg(eval_values(evals, map_, m, n, metric)) for m in methods]
        ax.bar(
            range(len(methods)),
            [s[0] for s in stats],
            yerr=[s[1] for s in stats],
            capsize=4,
            color=[_STYLE.get(m, {}).get("color", "C7") for m in methods],
        )
        ax.set_xticks(range(len(methods)), [label(m) for m in methods], rotation=30, ha="right")
        ax.set_ylabel(_UNITS.get(metric, metric))
        ax.set_title(f"{map_}, N = {n}")
        ax.grid(alpha=0.3, axis="y")
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def versus_n_figure(
    evals: list[dict], maps: list[str], counts: list[int], metric: str, path: Path, title: str, floor: bool = False
) -> Path:
    """``metric`` vs number of UAVs by method (Fig. 9 offloading, Fig. 10 MOS with the BS-only floor)."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(maps), figsize=(5.5 * len(maps), 4.2), squeeze=False)
    for ax, map_ in zip(axes[0], maps, strict=True):
        methods = _methods_in(evals, map_) + (["bs_only"] if floor else [])
        for m in methods:
            xs, mu, ci = [], [], []
            for n in sorted(counts):
                a, c = _agg(eval_values(evals, map_, m, n, metric))
                if np.isfinite(a):
                    xs.append(n)
                    mu.append(a)
                    ci.append(c)
            if not xs:
                continue
            mu_a, ci_a = np.asarray(mu), np.asarray(ci)
            st = dict(_STYLE.get(m, {}))
            ls = st.pop("ls", "-")
            ax.plot(xs, mu_a, linestyle=ls, label=label(m), **st)
            ax.fill_between(xs, mu_a - ci_a, mu_a + ci_a, color=st.get("color"), alpha=0.15, linewidth=0)
        ax.set_xlabel("number of UAVs N")
        ax.set_ylabel(_UNITS.get(metric, metric))
        ax.set_title(map_)
        ax.set_xticks(sorted(counts))
        ax.grid(alpha=0.3)
    axes[0][-1].legend(loc="best", fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def reward_mode_figure(evals: list[dict], maps: list[str], n: int, path: Path) -> Path:
    """Evaluated MOS of M-AGCDRL trained with the ``mos`` vs the ``paper`` reward."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.5, 4))
    width = 0.38
    for i, reward in enumerate(("mos", "paper")):
        stats = [_agg(eval_values(evals, m, "magcdrl", n, reward=reward)) for m in maps]
        ax.bar(
            np.arange(len(maps)) + (i - 0.5) * width,
            [s[0] for s in stats],
            width,
            yerr=[s[1] for s in stats],
            capsize=4,
            label=f"reward {reward}",
        )
    ax.set_xticks(range(len(maps)), maps)
    ax.set_ylabel(_UNITS["mean_mos"])
    ax.set_title(f"M-AGCDRL: training reward mode (N = {n})")
    ax.legend()
    ax.grid(alpha=0.3, axis="y")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def all_figures(
    curves: list[dict],
    evals: list[dict],
    maps: list[str],
    curve_uavs: int,
    counts: list[int],
    reward_maps: list[str],
    out_dir: Path,
    case: str | None = None,
) -> dict[str, Path]:
    """Write every figure of one information case's rows into ``out_dir``; returns ``{figure id: path}``.

    ``case``: the file names end in ``_<case>`` (``fig9_offloading_vs_n_local.png``) and the titles name it.
    """
    out_dir.mkdir(parents=True, exist_ok=True)
    sfx, in_case = (f"_{case}", f", {case} information") if case else ("", "")
    figs: dict[str, Path] = {}
    titles = {0: "Fig. 6", 1: "Fig. 7"}
    for i, map_ in enumerate(maps):
        fid = f"fig{6 + i}" if i < 2 else f"fig_curve_{map_}"
        figs[fid] = curve_figure(
            curves,
            map_,
            curve_uavs,
            out_dir / f"{fid}_{map_}_reward{sfx}.png",
            f"{titles.get(i, 'Training')}: total reward per episode, {map_}, N = {curve_uavs}{in_case}",
        )
    figs["fig8"] = bars_figure(
        evals,
        maps,
        curve_uavs,
        "uavs_offloading",
        out_dir / f"fig8_uavs_offloading{sfx}.png",
        f"Fig. 8: UAVs performing offloading, by method{in_case}",
    )
    all_counts = sorted({curve_uavs, *counts})
    figs["fig9"] = versus_n_figure(
        evals,
        maps,
        all_counts,
        "offloading_rate",
        out_dir / f"fig9_offloading_vs_n{sfx}.png",
        f"Fig. 9: offloading rate vs number of UAVs{in_case}",
    )
    figs["fig10"] = versus_n_figure(
        evals,
        maps,
        all_counts,
        "mean_mos",
        out_dir / f"fig10_mos_vs_n{sfx}.png",
        f"Fig. 10: mean MOS vs number of UAVs (BS only = floor){in_case}",
        floor=True,
    )
    if reward_maps:
        figs["reward"] = reward_mode_figure(evals, reward_maps, curve_uavs, out_dir / f"reward_mode{sfx}.png")
    return figs
