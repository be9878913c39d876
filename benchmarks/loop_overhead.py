"""What ``jaxmec train``'s loop costs between its jitted chunks, and what it costs to start.

Usage::

    python benchmarks/loop_overhead.py [--updates 80] [--rounds 2]
        [--out benchmarks/results/throughput/loop_overhead.json]

``jaxmec train`` (:func:`jaxmec.experiment.train.train`, in this process, the default config: grid10, N = 5, 4 seeds
sharded over the 2 host devices, chunks of 10 updates) trains ``--updates`` updates from scratch, ``--rounds``
times. Between two chunks the loop turns the metrics into rows, checks the parameters are finite (one compiled
check per layout, ``devices.finite_program``), updates the progress bar and rewrites the metrics files now and
then. From each run's ``metrics.jsonl``: the chunk's call (its ``sps`` column: dispatch to metrics on the host) and
the wall clock at the end of each chunk (``wall_time_s``); the loop's time between chunks is their difference, per
chunk, over the chunks after the first. The start is the time from the call of ``train.train`` to the end of the
first chunk (the config checks, the trace bank, and the initial state and first chunk compiled together by
``train.initial_state_and_first_chunk``, then run). ``jax.clear_caches()`` runs before each run and no persistent
compilation cache is set, so every run compiles.

The result has one row (``case`` ``"now"``) with the per-round figures, their medians and the loop's share of the
training wall.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput  # noqa: E402, F401  (sets the host devices before JAX starts)

# isort: split
import jax  # noqa: E402
from _common import machine_info, write_json  # noqa: E402

from jaxmec.experiment import train  # noqa: E402
from jaxmec.experiment.config import TrainConfig  # noqa: E402


def one_run(updates: int, work: Path) -> dict[str, Any]:
    """Train ``updates`` updates from scratch; the loop's per-chunk time and the start from the metrics."""
    out = Path(tempfile.mkdtemp(dir=work))
    jax.clear_caches()  # every run compiles (no persistent cache is set in this process)
    t0 = time.perf_counter()
    summary = train.train(TrainConfig(), out / "run", progress=False, stop_after=updates)
    elapsed = time.perf_counter() - t0
    cfg = json.loads((out / "run" / "config.json").read_text())
    rows = [json.loads(line) for line in (out / "run" / "metrics.jsonl").read_text().splitlines()]
    ends: dict[float, dict[str, Any]] = {}
    for row in rows:
        if row["seed"] == 0:
            ends.setdefault(row["wall_time_s"], row)
    walls = sorted(ends)
    per_chunk = cfg["updates_per_chunk"] * cfg["ppo"]["num_envs"] * cfg["ppo"]["num_steps"] * cfg["num_seeds"]
    calls = [per_chunk / ends[w]["sps"] for w in walls[1:]]
    between = [(b - a) - c for a, b, c in zip(walls[:-1], walls[1:], calls, strict=True)]
    # wall_time_s counts from the loop's start; the call's start is `elapsed - train_wall` earlier.
    start = walls[0] + elapsed - summary["wall_time_s"]
    return {
        "start_s": start,
        "layout_devices": len(jax.devices()),
        "between_chunks_ms": 1e3 * statistics.mean(between),
        "chunk_call_s": statistics.median(calls),
        "train_wall_s": summary["wall_time_s"],
        "chunks": len(walls),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--updates", type=int, default=80)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default="benchmarks/results/throughput/loop_overhead.json")
    args = ap.parse_args()
    load_before = os.getloadavg()
    rs: list[dict[str, Any]] = []
    with tempfile.TemporaryDirectory() as work:
        for r in range(args.rounds):
            got = one_run(args.updates, Path(work))
            rs.append(got)
            print(
                f"round {r}  start {got['start_s']:6.1f} s   between chunks "
                f"{got['between_chunks_ms']:6.0f} ms   chunk call {got['chunk_call_s']:.2f} s",
                flush=True,
            )
    row = {
        "case": "now",
        "rounds": rs,
        "start_s_median": statistics.median(r["start_s"] for r in rs),
        "between_chunks_ms_median": statistics.median(r["between_chunks_ms"] for r in rs),
        "chunk_call_s_median": statistics.median(r["chunk_call_s"] for r in rs),
    }
    between_s = row["between_chunks_ms_median"] / 1e3
    row["loop_share_of_wall"] = between_s / (between_s + row["chunk_call_s_median"])
    rows = [row]
    print(
        f"\nstart {row['start_s_median']:.1f} s;  between chunks {row['between_chunks_ms_median']:.0f} ms per chunk "
        f"({100 * row['loop_share_of_wall']:.1f}% of the wall)"
    )
    write_json(
        args.out,
        {
            "benchmark": "loop_overhead",
            "command": " ".join(sys.argv),
            "updates": args.updates,
            "rows": rows,
            "machine": machine_info(),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
    )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
