"""What ``jaxmec train``'s loop costs between its jitted chunks, and what it costs to start.

Usage::

    python benchmarks/loop_overhead.py [--updates 80] [--rounds 2] [--out benchmarks/results/loop_overhead.json]

``jaxmec train`` (:func:`jaxmec.experiment.train.train`, in this process, the default config: grid10, N = 5, 4 seeds
sharded over the 2 host devices, chunks of 10 updates) trains ``--updates`` updates from scratch. Between two chunks
the loop turns the metrics into rows, checks the parameters are finite, updates the progress bar, rewrites the
metrics files now and then. From each run's ``metrics.jsonl``: the chunk's call (its ``sps`` column: dispatch to
metrics on the host) and the wall clock at the end of each chunk (``wall_time_s``); the loop's time between chunks
is their difference, per chunk, over the chunks after the first. The start is the time from the call of
``train.train`` to the end of the first chunk (the config checks, the trace bank, the initial state and the first
chunk compiled and run) (``jax.clear_caches()`` before each run and no persistent
compilation cache, so every run compiles).

Two forms, interleaved over ``--rounds`` rounds (the host drifts 20-40% between processes, so only in-process
ratios are claimed):

* ``previous``: the parameter check built a new ``jax.jit`` per call (re-traced and re-lowered after every chunk),
  and the initial state was compiled and run before the first chunk was traced;
* ``now``: one check program per layout (``devices.finite_program``), and the initial state and the first chunk
  compiled together (``train.initial_state_and_first_chunk``).

The previous forms are rebound in the modules for the runs of that form (``_common.traced_with``).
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
import jax.numpy as jnp  # noqa: E402
from _common import machine_info, traced_with, write_json  # noqa: E402

from jaxmec.experiment import devices, train  # noqa: E402
from jaxmec.experiment.config import TrainConfig  # noqa: E402


def previous_all_finite(tree: Any, layout: devices.Layout) -> bool:
    """The check before: a fresh jitted closure per call."""

    def fin(t: Any) -> Any:
        oks = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(t) if jnp.issubdtype(x.dtype, jnp.inexact)]
        return jnp.all(jnp.stack(oks)) if oks else jnp.asarray(True)

    return bool(jax.device_get(jax.jit(fin, out_shardings=devices.replicated(layout))(tree)))


def previous_start(exp: Any, schedule: Any, layout: Any, shardings: Any, abstract: Any, env_params: Any) -> Any:
    """The start before: the initial state compiled and run, the first chunk jitted when the loop first needs it."""
    return exp.init_state(out_shardings=shardings), {}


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
    ap.add_argument("--out", default="benchmarks/results/loop_overhead.json")
    args = ap.parse_args()
    load_before = os.getloadavg()
    runs: dict[str, list[dict[str, Any]]] = {"previous": [], "now": []}
    with tempfile.TemporaryDirectory() as work:
        for r in range(args.rounds):
            for form in runs:
                if form == "previous":
                    got = traced_with(
                        devices,
                        "all_finite",
                        previous_all_finite,
                        lambda: traced_with(
                            train,
                            "initial_state_and_first_chunk",
                            previous_start,
                            lambda: one_run(args.updates, Path(work)),
                        ),
                    )
                else:
                    got = one_run(args.updates, Path(work))
                runs[form].append(got)
                print(
                    f"round {r}  {form:<9} start {got['start_s']:6.1f} s   between chunks "
                    f"{got['between_chunks_ms']:6.0f} ms   chunk call {got['chunk_call_s']:.2f} s",
                    flush=True,
                )
    rows = []
    for form, rs in runs.items():
        rows.append(
            {
                "case": form,
                "rounds": rs,
                "start_s_median": statistics.median(r["start_s"] for r in rs),
                "between_chunks_ms_median": statistics.median(r["between_chunks_ms"] for r in rs),
                "chunk_call_s_median": statistics.median(r["chunk_call_s"] for r in rs),
            }
        )
    prev, now = rows
    for row in rows:
        row["loop_share_of_wall"] = (
            row["between_chunks_ms_median"] / 1e3 / (row["between_chunks_ms_median"] / 1e3 + row["chunk_call_s_median"])
        )
    print(
        f"\nstart: {prev['start_s_median']:.1f} -> {now['start_s_median']:.1f} s;  between chunks: "
        f"{prev['between_chunks_ms_median']:.0f} -> {now['between_chunks_ms_median']:.0f} ms per chunk "
        f"({100 * prev['loop_share_of_wall']:.1f}% -> {100 * now['loop_share_of_wall']:.1f}% of the wall)"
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
