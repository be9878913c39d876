"""How evaluated quality grows with the training budget: mean MOS (deterministic and sampled) against env-steps.

Usage::

    python benchmarks/quality_vs_budget.py run --scenario grid10 --uavs 5 \\
        --budgets 100000,200000,400000,800000,1600000 --label defaults \\
        --out benchmarks/results/budget/grid10_n5_defaults.json [--set KEY=VALUE ...]
    python benchmarks/quality_vs_budget.py plot benchmarks/results/budget/*_n5_*.json \\
        --out docs/results/budget/quality_vs_budget.png
    python benchmarks/quality_vs_budget.py table benchmarks/results/budget/*_n5_*.json

``run``: one whole training run per budget (``--seeds`` seeds, that many env slots per seed, the training
config's defaults plus ``--set``). Each run is complete: its learning rate anneals and its imitation share
ends within its own budget, so a point is what a user gets who asks for that budget (not a checkpoint of a
longer run). Each run's final policy is evaluated as ``jaxmec eval`` does (held-out trace seeds, one
replicate per training seed, 95% Student-t CIs, the same episodes for every point), deterministic and
sampled. The greedy heuristic, the oracle, random and BS only are evaluated once on the same episodes, for
scale. Training wall times (compile included) are recorded per point.

The result file is rewritten after every point, so an interrupted curve keeps what it finished;
``run --resume`` with the same flags runs only the missing budgets.

``plot``: one figure per map with a curve per result file (deterministic solid, sampled dashed, 95% CI
bars) and the greedy heuristic and oracle as horizontal lines. ``table``: the same as markdown tables.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from jaxmec.commands import configure_cpu_devices

CPU_DEVICES = configure_cpu_devices([])

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_json  # noqa: E402

from jaxmec.experiment.config import config_dict, train_config  # noqa: E402
from jaxmec.experiment.evaluate import evaluate_run  # noqa: E402
from jaxmec.experiment.train import train  # noqa: E402
from jaxmec.validation import merge, nest_dotted, parse_set  # noqa: E402


def budgets_of(text: str) -> list[int]:
    """``"100000,200000"`` -> ``[100000, 200000]``; SystemExit naming the flag on anything else."""
    try:
        out = sorted({int(x) for x in text.split(",") if x.strip()})
    except ValueError:
        raise SystemExit(f"--budgets: expected comma-separated positive integers, got {text!r}") from None
    if not out or out[0] < 1:
        raise SystemExit(f"--budgets: expected comma-separated positive integers, got {text!r}")
    return out


#: The fields of a result file that say which curve it is: ``run --resume`` refuses a file whose fields differ.
CURVE_KEYS = ("label", "scenario", "num_uavs", "num_seeds", "episodes", "set")


def resumed_points(out: Path, header: dict[str, Any]) -> list[dict[str, Any]]:
    """The points already in ``out`` (for ``run --resume``); SystemExit naming the file and field on a mismatch."""
    if not out.exists():
        return []
    try:
        old = json.loads(out.read_text())
        points = list(old["points"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(
            f"{out}: cannot resume from it ({e}); expected a result file of `quality_vs_budget.py run`"
        ) from None
    for key in CURVE_KEYS:
        if old.get(key) != header[key]:
            raise SystemExit(
                f"{out}: cannot resume: its {key!r} is {old.get(key)!r}, this call's is "
                f"{header[key]!r} (use another --out, or the same flags)"
            )
    return points


def run(args: argparse.Namespace) -> None:
    """Train and evaluate one run per budget; write the result JSON after every point.

    The file is rewritten after each budget (``"complete": false`` and no ``references`` until the last),
    so an interrupted curve keeps its finished points; ``--resume`` skips the budgets already in the file.
    """
    base = merge({"scenario": args.scenario, "num_seeds": args.seeds}, nest_dotted("env.num_uavs", args.uavs))
    overrides = parse_set(args.set)
    budgets = budgets_of(args.budgets)
    root = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="jaxmec-qvb-"))
    header: dict[str, Any] = {
        "benchmark": "quality_vs_budget",
        "label": args.label,
        "scenario": args.scenario,
        "num_uavs": args.uavs,
        "num_seeds": args.seeds,
        "episodes": args.episodes,
        "set": args.set,
    }
    out = Path(args.out)
    points = resumed_points(out, header) if args.resume else []
    done = {p["env_steps_per_seed"] for p in points}

    def save(references: dict[str, Any] | None) -> None:
        write_json(
            out,
            {
                **header,
                "command": " ".join(sys.argv),
                "machine": machine_info(),
                "points": sorted(points, key=lambda p: p["env_steps_per_seed"]),
                "complete": references is not None,
                "references": references,
            },
        )

    last_run = None
    for budget in budgets:
        if budget in done:
            print(f"{args.label}: {budget:>9,} slots/seed already in {out}, skipped (--resume)", flush=True)
            continue
        cfg = train_config(merge(merge(base, {"total_steps": budget}), overrides))
        run_dir = root / f"budget_{budget}"
        t0 = time.perf_counter()
        summary = train(cfg, run_dir, overwrite=True, progress=False)
        train_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        pol = evaluate_run(run_dir, episodes=args.episodes, references=False, oracle_rows=False)["policies"]
        points.append(
            {
                "env_steps_per_seed": budget,
                "updates": summary["num_updates"],
                "train_wall_s": train_s,
                "eval_s": time.perf_counter() - t1,
                "config": config_dict(cfg),
                "mean_mos": pol["trained"]["mean_mos"],
                "mean_mos_sampled": pol["trained_sampled"]["mean_mos"],
            }
        )
        save(None)
        print(
            f"{args.label}: {budget:>9,} slots/seed ({summary['num_updates']} updates, {train_s:.0f} s): "
            f"deterministic {pol['trained']['mean_mos']['mean']:.4f} +- {pol['trained']['mean_mos']['ci95']:.4f}"
            f", sampled {pol['trained_sampled']['mean_mos']['mean']:.4f} +- "
            f"{pol['trained_sampled']['mean_mos']['ci95']:.4f}",
            flush=True,
        )
        last_run = run_dir
    if last_run is None:  # everything was resumed: the references need one trained run of this curve
        cfg = train_config(merge(merge(base, {"total_steps": budgets[0]}), overrides))
        last_run = root / "references"
        train(cfg, last_run, overwrite=True, progress=False)
    refs = evaluate_run(last_run, episodes=args.episodes, sampled=False)["policies"]
    scale = {k: refs[k]["mean_mos"] for k in ("greedy", "oracle", "bs_only", "random")}
    save(scale)
    print(
        f"{args.label}: greedy heuristic {scale['greedy']['mean']:.4f}, oracle {scale['oracle']['mean']:.4f}, "
        f"BS only {scale['bs_only']['mean']:.4f}; wrote {out}"
    )


def load_results(paths: list[str]) -> list[dict[str, Any]]:
    """The result files for ``plot`` / ``table``; SystemExit naming a file that is unreadable or incomplete."""
    results = []
    for path in paths:
        try:
            r = json.loads(Path(path).read_text())
        except (OSError, ValueError) as e:
            raise SystemExit(f"{path}: not a readable result file ({e})") from None
        if not r.get("references"):
            have = ", ".join(f"{p['env_steps_per_seed']:,}" for p in r.get("points", [])) or "none"
            raise SystemExit(
                f"{path}: incomplete curve (points for budgets {have}, no references yet); "
                "finish it with `quality_vs_budget.py run --resume` and the same flags"
            )
        results.append(r)
    return results


def plot(args: argparse.Namespace) -> None:
    """One panel per (map, N) of the given result files; writes ``--out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    results = load_results(args.results)
    panels = sorted({(r["scenario"], r["num_uavs"]) for r in results})
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), squeeze=False)
    for ax, (scen, n) in zip(axes[0], panels, strict=True):
        mine = [r for r in results if (r["scenario"], r["num_uavs"]) == (scen, n)]
        for i, r in enumerate(mine):
            x = [p["env_steps_per_seed"] for p in r["points"]]
            for key, style in (("mean_mos", "-o"), ("mean_mos_sampled", "--s")):
                y = [p[key]["mean"] for p in r["points"]]
                e = [p[key]["ci95"] for p in r["points"]]
                kind = "deterministic" if key == "mean_mos" else "sampled"
                ax.errorbar(x, y, yerr=e, fmt=style, color=f"C{i}", capsize=3, label=f"{r['label']}, {kind}")
        ref = mine[0]["references"]
        for name, color in (("greedy", "grey"), ("oracle", "black")):
            ax.axhline(ref[name]["mean"], color=color, linestyle=":", label=f"{name} ({ref[name]['mean']:.3f})")
        ax.set_xscale("log")
        ax.set_xlabel("training budget (env slots per seed)")
        ax.set_ylabel("mean MOS (held-out traces, 95% CI)")
        ax.set_title(f"{scen}, N = {n}")
        ax.legend(fontsize=7)
    fig.tight_layout()
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out, dpi=110)
    print(f"wrote {args.out}")


def table(args: argparse.Namespace) -> None:
    """Markdown table of the given result files: one row per budget, a column pair per file."""
    results = load_results(args.results)
    for scen, n in sorted({(r["scenario"], r["num_uavs"]) for r in results}):
        mine = [r for r in results if (r["scenario"], r["num_uavs"]) == (scen, n)]
        ref = mine[0]["references"]
        lo, hi = ref["bs_only"]["mean"], ref["oracle"]["mean"]
        print(f"\n{scen}, N = {n} (greedy heuristic {ref['greedy']['mean']:.3f}, oracle {hi:.3f}, BS only {lo:.3f})\n")
        print(
            "| env slots per seed | "
            + " | ".join(f"{r['label']}: deterministic (share) | sampled | train s" for r in mine)
            + " |"
        )
        print("|---" * (1 + 3 * len(mine)) + "|")
        budgets = sorted({p["env_steps_per_seed"] for r in mine for p in r["points"]})
        for b in budgets:
            cells = []
            for r in mine:
                p = next((q for q in r["points"] if q["env_steps_per_seed"] == b), None)
                if p is None:
                    cells += ["", "", ""]
                    continue
                d, s = p["mean_mos"], p["mean_mos_sampled"]
                cells += [
                    f"{d['mean']:.3f} +- {d['ci95']:.3f} ({(d['mean'] - lo) / (hi - lo):.2f})",
                    f"{s['mean']:.3f} +- {s['ci95']:.3f}",
                    f"{p['train_wall_s']:.0f}",
                ]
            print(f"| {b:,} | " + " | ".join(cells) + " |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="train and evaluate one run per budget")
    r.add_argument("--scenario", default="grid10", help="map (default grid10)")
    r.add_argument("--uavs", type=int, default=5, help="N (default 5)")
    r.add_argument("--seeds", type=int, default=4, help="training seeds (default 4)")
    r.add_argument(
        "--budgets",
        default="100000,200000,400000,800000,1600000",
        help="env slots per seed, one run each (default 100000,...,1600000)",
    )
    r.add_argument("--episodes", type=int, default=32, help="evaluation episodes per replicate (default 32)")
    r.add_argument("--label", default="run", help="name of this configuration in the results")
    r.add_argument("--out", required=True, help="result JSON")
    r.add_argument("--keep", default=None, help="keep the run folders under here (default: a temporary folder)")
    r.add_argument("--set", action="append", default=[], help="config overrides (KEY=VALUE, as jaxmec train)")
    r.add_argument(
        "--resume",
        action="store_true",
        help="keep the points already in --out (same label, map, N, seeds, episodes, --set) and run "
        "only the missing budgets",
    )
    p = sub.add_parser("plot", help="plot result files")
    p.add_argument("results", nargs="+", help="result JSONs of `run`")
    p.add_argument("--out", required=True, help="figure (.png)")
    t = sub.add_parser("table", help="print result files as markdown tables")
    t.add_argument("results", nargs="+", help="result JSONs of `run`")
    args = ap.parse_args()
    {"run": run, "plot": plot, "table": table}[args.cmd](args)


if __name__ == "__main__":
    main()
