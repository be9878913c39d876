"""Training throughput on 1 vs 2 devices (and 2 processes) for the same global batch.

Usage::

    python benchmarks/scaling.py [--envs 64] [--seeds 2] [--repeats 7]
        [--out benchmarks/results/throughput/scaling.json]

Each layout runs in its own subprocess (the host device count,
``XLA_FLAGS=--xla_force_host_platform_device_count=N``, and ``jax.distributed`` must be set
before JAX starts) and times the runner's jitted chunk (``updates_per_chunk`` PPO updates,
all seeds) exactly as ``jaxmec train`` builds it (:func:`jaxmec.experiment.loop.jit_chunk` with the
state's ``NamedSharding``s):

* ``1dev``: the plain 1-device path (``--shard none``);
* ``2dev-env`` / ``2dev-seed``: 2 forced host devices, envs / seeds sharded;
* ``2proc-env``: 2 processes x 1 device, ``jax.distributed`` on localhost, gloo collectives.

Figures: env-steps/s (env slots per second, all seeds) of the median chunk, the first call
(compile + run) and the load average around each layout. On a CPU-only machine the forced
host devices share the same cores (and XLA:CPU already uses several threads for one
device), so this measures the *overhead* of the sharded program and its collectives, not a
speed-up; on a machine with several accelerators (or hosts) each shard has its own chip.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

#: name -> (description, host devices per process, --shard, processes)
LAYOUTS: dict[str, dict] = {
    "1dev": {"what": "1 device", "host_devices": 1, "shard": "none", "processes": 1},
    "2dev-env": {"what": "2 devices, envs sharded", "host_devices": 2, "shard": "env", "processes": 1},
    "2dev-seed": {"what": "2 devices, seeds sharded", "host_devices": 2, "shard": "seed", "processes": 1},
    "2proc-env": {
        "what": "2 processes x 1 device, envs sharded (gloo)",
        "host_devices": 1,
        "shard": "env",
        "processes": 2,
    },
}


def worker(args: argparse.Namespace) -> None:
    """Time the chunk in this process's layout; process 0 prints ``RESULT {json}``."""
    from jaxmec.experiment import devices as distributed

    if args.processes > 1:
        distributed.initialize(args.coordinator, args.processes, args.process_id)
    import jax
    import numpy as np

    from jaxmec.experiment.config import train_config
    from jaxmec.experiment.experiment import Experiment
    from jaxmec.experiment.loop import jit_chunk

    cfg = train_config(
        {
            "scenario": args.scenario,
            "num_seeds": args.seeds,
            "ppo": {"num_envs": args.envs},
            "updates_per_chunk": args.chunk,
        }
    )
    exp = Experiment.build(cfg)
    algo, params, abstract = exp.algo, exp.env_params, exp.abstract_state
    layout = distributed.make_layout(
        cfg.num_seeds,
        cfg.ppo.num_envs,
        args.shard,
        None if args.shard != "none" else 1,
        distributed.env_shardable(abstract),
    )
    shardings = None
    if layout.mesh is not None:
        shardings = distributed.state_shardings(abstract, layout)
        params = distributed.put_replicated(params, layout)
    state = exp.init_state(out_shardings=shardings)
    chunk = jit_chunk(algo, cfg.updates_per_chunk, layout, shardings, label="benchmark")
    t0 = time.perf_counter()
    state, m = chunk(state, params)
    jax.block_until_ready(m)
    first = time.perf_counter() - t0
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        state, m = chunk(state, params)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    steps = cfg.updates_per_chunk * algo.steps_per_update * cfg.num_seeds
    med = float(np.median(times))
    if distributed.is_primary():
        print(
            "RESULT "
            + json.dumps(
                {
                    "env_steps_per_s": steps / med,
                    "env_steps_per_s_best": steps / min(times),
                    "chunk_s_median": med,
                    "chunk_s": times,
                    "first_call_s": first,
                    "env_steps_per_chunk": steps,
                    "layout": layout.describe() if layout.mesh is not None else {"devices": 1},
                    "mean_mos_last_chunk": float(np.nanmean(np.asarray(m["mean_mos"]))),
                }
            ),
            flush=True,
        )


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def run_layout(name: str, spec: dict, args: argparse.Namespace) -> dict:
    env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1")
    env["XLA_FLAGS"] = env.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={spec['host_devices']}"
    for k in ("JAXMEC_COORDINATOR", "JAXMEC_NUM_PROCESSES", "JAXMEC_PROCESS_ID"):
        env.pop(k, None)
    base = [
        sys.executable,
        __file__,
        "--worker",
        "--shard",
        spec["shard"],
        "--envs",
        str(args.envs),
        "--seeds",
        str(args.seeds),
        "--repeats",
        str(args.repeats),
        "--chunk",
        str(args.chunk),
        "--scenario",
        args.scenario,
        "--processes",
        str(spec["processes"]),
    ]
    if spec["processes"] > 1:
        base += ["--coordinator", f"127.0.0.1:{_free_port()}"]
    load0 = os.getloadavg()
    t0 = time.perf_counter()
    procs = [
        subprocess.Popen(
            base + ["--process-id", str(i)], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for i in range(spec["processes"])
    ]
    outs = [p.communicate(timeout=1800) for p in procs]
    for p, (_, err) in zip(procs, outs, strict=True):
        if p.returncode != 0:
            raise SystemExit(f"{name}: worker failed ({p.returncode}):\n{err[-3000:]}")
    line = next(x for x in outs[0][0].splitlines() if x.startswith("RESULT "))
    res = json.loads(line[len("RESULT ") :])
    res.update(
        what=spec["what"],
        wall_s=time.perf_counter() - t0,
        host_devices_per_process=spec["host_devices"],
        processes=spec["processes"],
        shard=spec["shard"],
        load_average_1min_before_after=[round(load0[0], 2), round(os.getloadavg()[0], 2)],
    )
    return res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="grid10")
    ap.add_argument("--envs", type=int, default=64, help="ppo.num_envs (per seed, global)")
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--chunk", type=int, default=2, help="updates per timed chunk")
    ap.add_argument("--repeats", type=int, default=7, help="timed chunks after the first")
    ap.add_argument("--layouts", default=",".join(LAYOUTS), help="comma-separated subset of the layouts")
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "throughput" / "scaling.json"))
    # worker mode (internal)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--shard", default="none", help=argparse.SUPPRESS)
    ap.add_argument("--processes", type=int, default=1, help=argparse.SUPPRESS)
    ap.add_argument("--process-id", type=int, default=0, help=argparse.SUPPRESS)
    ap.add_argument("--coordinator", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    sys.path.insert(0, str(Path(__file__).parent))
    from _common import machine_info

    results = {}
    for name in [x.strip() for x in args.layouts.split(",") if x.strip()]:
        print(f"{name} ...", file=sys.stderr, flush=True)
        results[name] = run_layout(name, LAYOUTS[name], args)
    base = results.get("1dev", {}).get("env_steps_per_s")
    print(f"\n{'layout':45s} {'env-steps/s':>12s} {'vs 1 device':>12s} {'first call s':>13s} {'load 1 min':>12s}")
    for name, r in results.items():
        rel = f"{r['env_steps_per_s'] / base:.2f}x" if base else "-"
        print(
            f"{LAYOUTS[name]['what']:45s} {r['env_steps_per_s']:12,.0f} {rel:>12s} {r['first_call_s']:13.1f} "
            f"{str(r['load_average_1min_before_after']):>12s}"
        )
    out = {
        "what": "train env-steps/s of the runner's jitted chunk, same global batch, 1 vs 2 devices/processes",
        "note": (
            "CPU only: the 2 forced host devices (or 2 processes) share the same cores, so this is the "
            "overhead of the partitioned program and its collectives, not a speed-up"
        ),
        "config": {
            "scenario": args.scenario,
            "num_envs": args.envs,
            "num_seeds": args.seeds,
            "updates_per_chunk": args.chunk,
            "repeats": args.repeats,
            "other": "TrainConfig defaults",
        },
        "machine": machine_info(),
        "results": results,
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.out}", file=sys.stderr)


if __name__ == "__main__":
    main()
