"""Training throughput of each learner ingredient at several N: difference rewards vs the team reward, the GAT
(M-AGCDRL) vs AC, parallel vs sequential decoding, all in one process, rounds interleaved (A, B, C, A, B, C, ...)
so the ratios survive the shared host's drift.

Usage::

    python benchmarks/ingredient_cost.py [--uavs 5,10] [--rounds 2] [--repeats 3] [--scenario grid10]
        [--out benchmarks/results/throughput/ingredients.json] [--set KEY=VALUE ...]

Each case is the runner's jitted, seed-vmapped training chunk as ``jaxmec train`` runs it (seeds sharded over
the host devices), timed by ``train_throughput.time_chunk`` (median of ``--repeats`` calls after the compile).
The imitation term is off by default (``ppo.imitation_coef=0``: what 70% of a default run's updates compute,
and the DAgger expert would otherwise blur the reward's cost); ``--set`` overrides any config field for every
case. The JSON records each round's env-steps/s (env slots per second, all seeds), the medians over rounds,
and each case's ratio to the defaults' (``magcdrl`` with difference rewards) at the same N.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy as np  # noqa: E402
import train_throughput as tt  # noqa: E402  (sets the host devices before JAX starts)
from _common import machine_info, write_json  # noqa: E402

from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.validation import merge, parse_set  # noqa: E402

#: (case label, overrides): the defaults, then one ingredient changed each.
CASES: tuple[tuple[str, dict[str, Any]], ...] = (
    ("magcdrl, difference rewards (defaults)", {"algo": "magcdrl", "env": {"credit": "difference"}}),
    ("magcdrl, team reward", {"algo": "magcdrl", "env": {"credit": "team"}}),
    ("ac, difference rewards", {"algo": "ac", "env": {"credit": "difference"}}),
    (
        "magcdrl, sequential decoding",
        {"algo": "magcdrl", "env": {"credit": "difference"}, "network": {"decoding": "sequential"}},
    ),
)


def uavs_of(text: str) -> list[int]:
    """``"5,10"`` -> ``[5, 10]``; SystemExit naming the flag on anything else."""
    try:
        out = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise SystemExit(f"--uavs: expected comma-separated positive integers, got {text!r}") from None
    if not out or min(out) < 1:
        raise SystemExit(f"--uavs: expected comma-separated positive integers, got {text!r}")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="grid10")
    ap.add_argument("--uavs", default="5,10", help="N values (default 5,10)")
    ap.add_argument("--rounds", type=int, default=2, help="interleaved rounds over all cases (default 2)")
    ap.add_argument("--repeats", type=int, default=3, help="timed calls per case and round (default 3)")
    ap.add_argument("--out", default="benchmarks/results/throughput/ingredients.json")
    ap.add_argument("--set", action="append", default=[], help="config overrides for every case (KEY=VALUE)")
    args = ap.parse_args()
    base = merge({"scenario": args.scenario, "ppo": {"imitation_coef": 0.0}}, parse_set(args.set))
    cases = [
        (n, label, merge(merge(base, over), {"env": {"num_uavs": n}}))
        for n in uavs_of(args.uavs)
        for label, over in CASES
    ]
    load_before = os.getloadavg()
    runs: dict[str, list[float]] = {f"N = {n}: {label}": [] for n, label, _ in cases}
    for r in range(args.rounds):
        for n, label, over in cases:
            sps = tt.time_chunk(train_config(over), repeats=args.repeats)["sps"]
            runs[f"N = {n}: {label}"].append(sps)
            print(f"round {r}: N = {n:>2}, {label:<40} {sps:>9,.0f} env-steps/s", flush=True)
    rows = []
    for n, label, over in cases:
        med = float(np.median(runs[f"N = {n}: {label}"]))
        ref = float(np.median(runs[f"N = {n}: {CASES[0][0]}"]))
        rows.append(
            {
                "num_uavs": n,
                "case": label,
                "overrides": over,
                "sps_rounds": runs[f"N = {n}: {label}"],
                "sps_median": med,
                "ratio_to_defaults": med / ref,
            }
        )
    print(f"\n{'N':>3}  {'case':<40} {'env-steps/s':>12} {'x defaults':>10}")
    for row in rows:
        print(f"{row['num_uavs']:>3}  {row['case']:<40} {row['sps_median']:>12,.0f} {row['ratio_to_defaults']:>10.2f}")
    write_json(
        args.out,
        {
            "benchmark": "ingredient_cost",
            "command": " ".join(sys.argv),
            "rows": rows,
            "rounds": args.rounds,
            "repeats": args.repeats,
            "machine": machine_info(),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
