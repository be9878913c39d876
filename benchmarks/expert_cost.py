"""What the imitation expert costs per training run: the greedy heuristic for 30% of the updates against the
lookahead planner labelling every 8th env over the whole run, and against the default label stride (every 8th env
up to N = 5, every 4th at N = 10: :func:`jaxmec.agents.imitation.label_stride`).

Usage::

    python benchmarks/expert_cost.py [--uavs 5,10] [--rounds 2] [--out benchmarks/results/expert_cost.json]

The runner's jitted, seed-vmapped training chunk as ``jaxmec train`` runs it (grid10, 4 seeds, every other
setting the default), via ``train_throughput.time_chunk``, for three configurations, interleaved over
``--rounds`` rounds in one process (the host drifts by 20-40% between processes, so only these in-process
ratios are claimed):

* ``greedy expert``: ``ppo.expert=greedy`` (the chunks of the first 30% of a run with the ninth round's previous
  defaults, ``imitation_share=0.3``);
* ``no expert``: ``ppo.imitation_coef=0`` (what the other 70% of such a run cost);
* ``lookahead every 8th env``: ``ppo.expert=lookahead ppo.imitation_share=1 ppo.imitation_label_every=8`` (every
  chunk of a run with the ninth to seventeenth rounds' defaults);
* ``lookahead, default stride``: the same with ``ppo.imitation_label_every=0`` (the eighteenth round's default;
  at N <= 5 the same program as every 8th env, so it is timed only where the stride differs).

A whole run's env-steps/s follows from the chunk rates: ``1 / (0.3 / greedy + 0.7 / none)`` for the previous
defaults, the lookahead rates for the later ones (the ``run`` rows).
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput as tt  # noqa: E402  (sets the host devices before JAX starts)
from _common import machine_info, write_json  # noqa: E402

from jaxmec.agents.imitation import label_stride  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402

CASES: dict[str, dict[str, Any]] = {
    "greedy expert": {"expert": "greedy", "imitation_share": 0.3, "imitation_label_every": 1},
    "no expert": {"imitation_coef": 0.0},
    "lookahead every 8th env": {"expert": "lookahead", "imitation_share": 1.0, "imitation_label_every": 8},
    "lookahead, default stride": {"expert": "lookahead", "imitation_share": 1.0, "imitation_label_every": 0},
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--uavs", default="5,10", help="comma-separated N (default 5,10)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/expert_cost.json")
    args = ap.parse_args()
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    for n in (int(x) for x in args.uavs.split(",")):
        cases = [c for c in CASES if c != "lookahead, default stride" or label_stride(0, n) != 8]
        sps: dict[str, list[float]] = {c: [] for c in cases}
        for r in range(args.rounds):
            for case in cases:
                ppo = CASES[case]
                cfg = train_config({"scenario": "grid10", "env": {"num_uavs": n}, "ppo": ppo})
                sps[case].append(tt.time_chunk(cfg, repeats=3)["sps"])
                print(f"N = {n:>2}  round {r}  {case:<26} {sps[case][-1]:>10,.0f} env-steps/s", flush=True)
        med = {c: float(statistics.median(s)) for c, s in sps.items()}
        rows += [
            {"part": "training chunk", "num_uavs": n, "case": c, "sps_rounds": sps[c], "sps_median": med[c]}
            for c in cases
        ]
        before = 1.0 / (0.3 / med["greedy expert"] + 0.7 / med["no expert"])
        every8 = med["lookahead every 8th env"]
        after = med.get("lookahead, default stride", every8)
        rows += [
            {"part": "run", "num_uavs": n, "case": "eighth round's defaults (greedy, 30%)", "sps_median": before},
            {
                "part": "run",
                "num_uavs": n,
                "case": "ninth round's defaults (lookahead, every 8th env)",
                "sps_median": every8,
                "x_previous": every8 / before,
            },
            {
                "part": "run",
                "num_uavs": n,
                "case": f"defaults (lookahead, every {label_stride(0, n)}th env)",
                "sps_median": after,
                "x_previous": after / every8,
            },
        ]
    for row in rows:
        extra = f"  x{row['x_previous']:.2f}" if "x_previous" in row else ""
        print(f"{row['part']:<15} N = {row['num_uavs']:>2}  {row['case']:<50} {row['sps_median']:>10,.0f}{extra}")
    write_json(
        args.out,
        {
            "benchmark": "expert_cost",
            "machine": machine_info(),
            "rounds": args.rounds,
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
            "rows": rows,
        },
    )


if __name__ == "__main__":
    main()
