"""Probe (issue 14): where XLA:CPU's limits are for jaxmec's programs on this host, measured in one process.

Four parts, each an A/B of programs compiled from the same trace (or timed alone), never across processes (the
host drifts 20-40% between them):

* ``kernels``: the learner's largest matmuls, the local encoder's at one learning minibatch of the default
  config (``[2, 1000, 484] x [2, 484, 32]``: 2 seeds per device, 64 envs x 25 slots / 8 minibatches x N = 5
  agents), forward, input gradient and weight gradient, each compiled three ways: XLA's defaults, oneDNN
  (``xla_cpu_use_onednn``) and YNNPACK's fusions off (``xla_cpu_experimental_ynn_fusion_type=""``). Beside them a
  ``2048^3`` matmul, the rate a large matmul reaches on the same cores.
* ``env options``: the env step (``B`` envs x 100 slots, every output consumed, as
  ``benchmarks/observation_packing.py`` times it) compiled with XLA's defaults and with each compile option of
  :data:`ENV_OPTIONS`, whether the outputs are bit-identical, and the rates, interleaved.
* ``train options``: ``jaxmec train``'s chunk (as below) compiled with XLA's defaults and with each option of
  :data:`TRAIN_OPTIONS`, whether two chained chunks give the same state and metrics, and the rates, interleaved.
* ``seed reductions``: ``jaxmec train``'s chunk (grid10, the defaults, 4 seeds over 2 host devices) as one SPMD
  program over the (seed, env) mesh, the form before the nineteenth round (the env's "any env done" and PPO's "any
  truncation" tests are ``pmax`` over the seed ``vmap``, i.e. an all-reduce across the devices every slot),
  against the chunk ``jaxmec train`` compiles now (:func:`~jaxmec.experiment.devices.seed_local`: under
  ``jax.shard_map`` over the seed mesh axis each device reduces over its own seeds, no collective). The two must
  give the same state and metrics bit for bit (NaN equal to NaN: a metric with no finished episode).
* ``census``: one profiled call of the chunk ``jaxmec train`` compiles (``jax.profiler``): how many XLA ops it
  runs, how many take under 5 us, and the ops' time grouped by how often each runs per chunk (the loop it sits
  in).

Usage::

    python benchmarks/xla_cpu_limits.py [--parts kernels,env,seeds,census] [--rounds 5] [--batch 4096]
    # writes benchmarks/results/xla_cpu_limits.json
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from jaxmec.commands import configure_cpu_devices  # noqa: E402, I001  (before JAX starts: 2 host devices)

configure_cpu_devices([])

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
from _common import machine_info, write_json  # noqa: E402
from env_throughput import slice_slots  # noqa: E402
from observation_packing import rollout_fn  # noqa: E402

from jaxmec.agents.base import SEED_AXIS  # noqa: E402
from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment import devices  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.experiment.experiment import Experiment  # noqa: E402
from jaxmec.experiment.loop import jit_chunk  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

#: Compile options of the ``kernels`` part (besides XLA's defaults).
KERNEL_OPTIONS: dict[str, dict[str, Any]] = {
    "onednn": {"xla_cpu_use_onednn": True},
    "ynnpack fusions off": {"xla_cpu_experimental_ynn_fusion_type": ""},
}
#: Compile options of the ``env options`` part (besides XLA's defaults).
ENV_OPTIONS: dict[str, dict[str, Any]] = {
    "concurrency scheduler off": {"xla_cpu_enable_concurrency_optimized_scheduler": False},
    "fusion emitters off": {"xla_cpu_use_fusion_emitters": False},
    "fast min/max": {"xla_cpu_enable_fast_min_max": True},
    "ynnpack fusions off": {"xla_cpu_experimental_ynn_fusion_type": ""},
}
#: Compile options of the ``train options`` part (besides XLA's defaults).
TRAIN_OPTIONS: dict[str, dict[str, Any]] = {
    "concurrency scheduler off": {"xla_cpu_enable_concurrency_optimized_scheduler": False},
    "ynnpack fusions off": {"xla_cpu_experimental_ynn_fusion_type": ""},
}
PARTS: tuple[str, ...] = ("kernels", "env", "train", "seeds", "census")
#: The two forms of the ``seed reductions`` part.
SPMD = "one SPMD program (before)"
SHIPPED = "shard_map per device (now)"


def median_seconds(fn: Any, args: tuple, repeats: int) -> float:
    """Median wall time of ``fn(*args)`` (blocking) over ``repeats`` calls, after one warm-up call."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def compile_variants(lowered: Any, options: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """``{"defaults": compiled, name: compiled with options[name], ...}`` of one lowered program."""
    return {"defaults": lowered.compile(), **{k: lowered.compile(compiler_options=o) for k, o in options.items()}}


def same_outputs(a: Any, b: Any) -> bool:
    """Whether two pytrees of arrays are equal bit for bit, NaN equal to NaN."""
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    return len(la) == len(lb) and all(
        np.array_equal(np.asarray(x), np.asarray(y), equal_nan=True) for x, y in zip(la, lb, strict=True)
    )


def kernel_rows(repeats: int) -> list[dict[str, Any]]:
    """The ``kernels`` part: one row per (matmul, compile variant), and the large matmul's rate."""
    s, r, k, f = 2, 1000, 484, 32
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    x, g, w = (
        jax.random.normal(keys[0], (s, r, k)),
        jax.random.normal(keys[1], (s, r, f)),
        jax.random.normal(keys[2], (s, k, f)),
    )
    big = jax.random.normal(keys[0], (2048, 2048))
    peak_s = median_seconds(jax.jit(jnp.dot), (big, big), repeats)
    peak = 2 * 2048**3 / peak_s / 1e9
    rows = [{"part": "kernels", "case": "2048^3 matmul (defaults)", "us": peak_s * 1e6, "gflop_s": peak}]
    fns = {
        "forward x w": lambda x, g, w: jnp.einsum("srk,skf->srf", x, w),
        "input gradient g w^T": lambda x, g, w: jnp.einsum("srf,skf->srk", g, w),
        "weight gradient x^T g": lambda x, g, w: jnp.einsum("srk,srf->skf", x, g),
    }
    for name, fn in fns.items():
        variants = compile_variants(jax.jit(fn).lower(x, g, w), KERNEL_OPTIONS)
        ref = variants["defaults"](x, g, w)
        for label, c in variants.items():
            sec = median_seconds(c, (x, g, w), repeats)
            gf = 2 * s * r * k * f / sec / 1e9
            rows.append(
                {
                    "part": "kernels",
                    "case": f"{name} ({label})",
                    "us": sec * 1e6,
                    "gflop_s": gf,
                    "share_of_2048_matmul": gf / peak,
                    "bit_identical_to_defaults": same_outputs(c(x, g, w), ref),
                }
            )
            print(
                f"kernels  {name:<24} {label:<20} {sec * 1e6:8.1f} us  {gf:6.1f} GFLOP/s ({gf / peak:.0%} of the "
                f"2048^3 matmul's {peak:.0f})",
                flush=True,
            )
    return rows


def env_rows(batch: int, rounds: int) -> list[dict[str, Any]]:
    """The ``env options`` part: one row per compile variant of the env rollout."""
    bank = slice_slots(load(default_trace_path("grid10")), 100)
    env = UAVMecEnv(EnvConfig(num_uavs=5, episode_slots=100), bank)
    params = env.default_params()
    variants = compile_variants(jax.jit(rollout_fn(env, params, batch, True)).lower(jax.random.PRNGKey(0)), ENV_OPTIONS)
    ref = variants["defaults"](jax.random.PRNGKey(5))
    secs: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(rounds):
        for label, c in variants.items():
            secs[label].append(median_seconds(c, (jax.random.PRNGKey(i),), 1))
    base = statistics.median(secs["defaults"])
    rows = []
    for label, s in secs.items():
        med = statistics.median(s)
        rows.append(
            {
                "part": "env options",
                "case": label,
                "sps_median": batch * 100 / med,
                "sps_rounds": [batch * 100 / x for x in s],
                "x_vs_defaults": base / med,
                "bit_identical_to_defaults": same_outputs(variants[label](jax.random.PRNGKey(5)), ref),
            }
        )
        print(
            f"env      {label:<28} {rows[-1]['sps_median']:>10,.0f} env-steps/s  x{base / med:.2f}  "
            f"same outputs: {rows[-1]['bit_identical_to_defaults']}",
            flush=True,
        )
    return rows


def training_chunk(k: int, options: dict[str, Any] | None = None) -> tuple[Any, Any, Any, Any, Any]:
    """``(shipped, spmd, state, params, env-steps per call)``: the default training chunk of ``k`` updates as
    ``jaxmec train`` compiles it (:func:`~jaxmec.experiment.loop.jit_chunk`: the seeds' program per device under
    ``shard_map``), with the compile ``options``, and as one SPMD program over the mesh (the form before the
    nineteenth round; ``None`` when ``options`` are given)."""
    cfg = train_config({"scenario": "grid10", "updates_per_chunk": k})
    exp = Experiment.build(cfg)
    layout = devices.make_layout(
        cfg.num_seeds, cfg.ppo.num_envs, "auto", None, devices.env_shardable(exp.abstract_state), quiet=True
    )
    if layout.mesh is None or layout.env_shards != 1:
        raise SystemExit(f"seed reductions: needs seeds sharded over >= 2 host devices, got {layout.describe()}")
    shardings = devices.state_shardings(exp.abstract_state, layout)
    params = devices.put_replicated(exp.env_params, layout)
    state = exp.init_state(out_shardings=shardings)
    shipped = jit_chunk(exp.algo, k, layout, shardings, label="xla_cpu_limits", donate=False).lower(state, params)
    steps = k * cfg.ppo.num_envs * cfg.ppo.num_steps * cfg.num_seeds
    if options is not None:
        return shipped.compile(compiler_options=options) if options else shipped.compile(), None, state, params, steps
    rep = devices.replicated(layout)
    spmd = jax.jit(
        jax.vmap(exp.algo.make_chunk(k), in_axes=(0, None), axis_name=SEED_AXIS),
        in_shardings=(shardings, rep),
        out_shardings=(shardings, rep),
    )
    return shipped.compile(), spmd.lower(state, params).compile(), state, params, steps


def chained(compiled: Any, state: Any, params: Any, n: int = 2) -> Any:
    """``(state, metrics)`` after ``n`` chained calls of a compiled chunk from ``state``."""
    metrics = None
    for _ in range(n):
        state, metrics = compiled(state, params)
    return state, metrics


def train_option_rows(rounds: int) -> list[dict[str, Any]]:
    """The ``train options`` part: the default chunk compiled with each of :data:`TRAIN_OPTIONS`."""
    variants = {"defaults": training_chunk(4, {})}
    variants.update({label: training_chunk(4, o) for label, o in TRAIN_OPTIONS.items()})
    _, _, state, params, steps = variants["defaults"]
    ref = chained(variants["defaults"][0], state, params)
    secs: dict[str, list[float]] = {k: [] for k in variants}
    for i in range(rounds):
        order = list(variants.items())
        for label, v in order if i % 2 == 0 else order[::-1]:
            secs[label].append(median_seconds(v[0], (v[2], v[3]), 1))
    base = statistics.median(secs["defaults"])
    rows = []
    for label, s in secs.items():
        med = statistics.median(s)
        v = variants[label]
        same = same_outputs(chained(v[0], v[2], v[3]), ref)
        rows.append(
            {
                "part": "train options",
                "case": label,
                "sps_median": steps / med,
                "sps_rounds": [steps / x for x in s],
                "x_vs_defaults": base / med,
                "bit_identical_after_2_chunks": same,
            }
        )
        print(
            f"train    {label:<28} {steps / med:>10,.0f} env-steps/s  x{base / med:.2f}  same state and metrics: "
            f"{same}",
            flush=True,
        )
    return rows


def seed_rows(rounds: int) -> list[dict[str, Any]]:
    """The ``seed reductions`` part: the two compiled chunks' rates and whether they agree bit for bit."""
    local, spmd, state, params, steps = training_chunk(4)
    same = same_outputs(chained(spmd, state, params), chained(local, state, params))
    collectives = [c.as_text().count("all-reduce(") for c in (spmd, local)]
    secs: dict[str, list[float]] = {SPMD: [], SHIPPED: []}
    for i in range(rounds):
        order = list(zip(secs, (spmd, local), strict=True))
        for label, c in order if i % 2 == 0 else order[::-1]:
            secs[label].append(median_seconds(c, (state, params), 1))
    base = statistics.median(secs[SPMD])
    rows = []
    for (label, s), n_ar in zip(secs.items(), collectives, strict=True):
        med = statistics.median(s)
        rows.append(
            {
                "part": "seed reductions",
                "case": label,
                "sps_median": steps / med,
                "sps_rounds": [steps / x for x in s],
                "x_vs_spmd": base / med,
                "all_reduce_ops_in_hlo": n_ar,
                "bit_identical_after_2_chunks": same,
            }
        )
        print(
            f"seeds    {label:<28} {steps / med:>10,.0f} env-steps/s  x{base / med:.2f}  all-reduce ops {n_ar}  "
            f"same state and metrics: {same}",
            flush=True,
        )
    return rows


def census_rows() -> list[dict[str, Any]]:
    """The ``census`` part: XLA ops of one profiled training chunk, grouped by how often each runs."""
    shipped, _, state, params, _ = training_chunk(4, {})
    jax.block_until_ready(shipped(state, params))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            jax.block_until_ready(shipped(state, params))
        path = sorted(glob.glob(f"{d}/**/*.trace.json.gz", recursive=True))[-1]
        trace = json.load(gzip.open(path))
    events = trace["traceEvents"] if isinstance(trace, dict) else trace
    skip = ("ThunkExecutor", "$", "PjRt", "Execute", "ThreadpoolListener", "end:", "while", "conditional")
    count: collections.Counter[str] = collections.Counter()
    dur: collections.Counter[str] = collections.Counter()
    short = 0
    for e in events:
        if e.get("ph") == "X" and "dur" in e and not e["name"].startswith(skip):
            count[e["name"]] += 1
            dur[e["name"]] += e["dur"]
            short += e["dur"] < 5
    groups: dict[int, list[float]] = collections.defaultdict(lambda: [0, 0, 0.0])
    names: dict[int, str] = {}
    for name, c in count.items():
        groups[c][0] += 1
        groups[c][1] += c
        groups[c][2] += dur[name]
        names[c] = name
    total_us = sum(dur.values())
    n_events = sum(count.values())
    rows = [
        {
            "part": "census",
            "case": "all leaf ops (both devices)",
            "events": n_events,
            "events_under_5_us": short,
            "op_seconds": total_us / 1e6,
        }
    ]
    print(
        f"census   {n_events:,} op events in one chunk ({short / n_events:.0%} under 5 us), "
        f"{total_us / 1e6:.2f} op-seconds on both devices",
        flush=True,
    )
    for runs, (ops, ev, us) in sorted(groups.items(), key=lambda kv: -kv[1][2])[:8]:
        only = names[runs] if ops == 1 else None  # a group of one op: name it (e.g. a collective's rendezvous)
        rows.append(
            {
                "part": "census",
                "case": f"ops run {runs} times per chunk",
                "distinct_ops": ops,
                "events": ev,
                "op_seconds": us / 1e6,
                "share_of_op_time": us / total_us,
                "us_per_event": us / ev,
                "op": only,
            }
        )
        print(
            f"census   run {runs:>5}x per chunk: {ops:>4} ops, {us / total_us:5.1%} of op time, "
            f"{us / ev:7.1f} us per event{'  (' + only + ')' if only else ''}",
            flush=True,
        )
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {', '.join(PARTS)}")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved rounds / repeats (default 5)")
    ap.add_argument("--batch", type=int, default=4096, help="envs of the env part (default 4096)")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "xla_cpu_limits.json"))
    args = ap.parse_args()
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        raise SystemExit(f"--parts: unknown {', '.join(unknown)}; expected some of {', '.join(PARTS)}")
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    if "kernels" in parts:
        rows += kernel_rows(max(args.rounds, 10))
    if "env" in parts:
        rows += env_rows(args.batch, args.rounds)
    if "train" in parts:
        rows += train_option_rows(args.rounds)
    if "seeds" in parts:
        rows += seed_rows(args.rounds)
    if "census" in parts:
        rows += census_rows()
    out = write_json(
        args.out,
        {
            "benchmark": "xla_cpu_limits",
            "command": " ".join(sys.argv),
            "rows": rows,
            "rounds": args.rounds,
            "machine": machine_info(),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
    )
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
