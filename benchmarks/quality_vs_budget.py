"""How evaluated quality grows with the training budget: mean MOS (deterministic and sampled) against env-steps.

Usage::

    python benchmarks/quality_vs_budget.py --scenario grid10 --uavs 5 --budget 800000 --points 8 \\
        --label defaults --out benchmarks/results/quality_vs_budget_grid10_defaults.json [--set KEY=VALUE ...]

One training run (``--seeds`` seeds, ``--budget`` env slots per seed, the training config's defaults plus
``--set``) checkpoints ``--points`` times; every checkpoint is then evaluated as ``jaxmec eval`` does
(held-out trace seeds, one replicate per training seed, 95% Student-t CIs) for the deterministic and the
sampled policy. The learning rate anneals over the *whole* run, so an intermediate point is the policy
at that share of a longer run, not a shorter run of its own (the last point is). The greedy heuristic,
the oracle and BS only are evaluated once on the same episodes, for scale. Wall times are recorded.
"""

from __future__ import annotations

import argparse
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
from jaxmec.experiment.experiment import Experiment  # noqa: E402
from jaxmec.experiment.rundir import checkpoint_steps  # noqa: E402
from jaxmec.experiment.train import train  # noqa: E402
from jaxmec.validation import merge, nest_dotted, parse_set  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="grid10", help="map (default grid10)")
    ap.add_argument("--uavs", type=int, default=5, help="N (default 5)")
    ap.add_argument("--seeds", type=int, default=4, help="training seeds (default 4)")
    ap.add_argument("--budget", type=int, default=800_000, help="env slots per seed of the run (default 800000)")
    ap.add_argument("--points", type=int, default=8, help="evaluated checkpoints (default 8)")
    ap.add_argument("--episodes", type=int, default=32, help="evaluation episodes per replicate (default 32)")
    ap.add_argument("--label", default="run", help="name of this configuration in the results")
    ap.add_argument("--out", required=True, help="result JSON")
    ap.add_argument("--keep", default=None, help="keep the run folder here (default: a temporary folder)")
    ap.add_argument("--set", action="append", default=[], help="config overrides (KEY=VALUE, as jaxmec train)")
    args = ap.parse_args()

    data = merge({"scenario": args.scenario, "num_seeds": args.seeds, "total_steps": args.budget},
                 nest_dotted("env.num_uavs", args.uavs))
    cfg0 = train_config(merge(data, parse_set(args.set)))
    probe = train_config(config_dict(cfg0))
    updates = Experiment.build(probe).algo.num_updates
    every = max(1, updates // args.points)
    chunk = next(c for c in range(min(probe.updates_per_chunk, every), 0, -1) if every % c == 0)
    cfg = train_config(merge(config_dict(cfg0), {"checkpoint_every": every, "updates_per_chunk": chunk,
                                                 "keep_checkpoints": args.points + 2}))
    run = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="jaxmec-qvb-")) / "run"
    t0 = time.perf_counter()
    summary = train(cfg, run, overwrite=True, progress=False)
    train_s = time.perf_counter() - t0
    points: list[dict[str, Any]] = []
    steps_per_update = summary["num_updates"] and args.budget // summary["num_updates"]
    for step in checkpoint_steps(run):
        t1 = time.perf_counter()
        res = evaluate_run(run, episodes=args.episodes, references=False, oracle_rows=False, step=step)
        pol = res["policies"]
        points.append({
            "update": step, "env_steps_per_seed": step * steps_per_update,
            "mean_mos": pol["trained"]["mean_mos"], "mean_mos_sampled": pol["trained_sampled"]["mean_mos"],
            "eval_s": time.perf_counter() - t1,
        })
        print(f"{args.label}: update {step:5d} ({step * steps_per_update:>9,} slots/seed): deterministic "
              f"{pol['trained']['mean_mos']['mean']:.4f} +- {pol['trained']['mean_mos']['ci95']:.4f}, sampled "
              f"{pol['trained_sampled']['mean_mos']['mean']:.4f} +- {pol['trained_sampled']['mean_mos']['ci95']:.4f}",
              flush=True)
    refs = evaluate_run(run, episodes=args.episodes, sampled=False)["policies"]
    scale = {k: refs[k]["mean_mos"] for k in ("greedy", "oracle", "bs_only", "random")}
    write_json(args.out, {
        "benchmark": "quality_vs_budget", "label": args.label, "command": " ".join(sys.argv),
        "machine": machine_info(), "config": config_dict(cfg), "train_wall_s": train_s,
        "updates": summary["num_updates"], "points": points, "references": scale,
    })
    print(f"{args.label}: training {train_s:.0f} s; greedy heuristic {scale['greedy']['mean']:.4f}, oracle "
          f"{scale['oracle']['mean']:.4f}, BS only {scale['bs_only']['mean']:.4f}; wrote {args.out}")


if __name__ == "__main__":
    main()
