"""Throughput of the tabular baselines: episodes per second and the paper's 5000 episodes.

For ``qlearning`` and ``om-qlearning`` on the shipped grid10 trace (N = 5 UAVs, the default
10 x 10 x 4 lattice, planar9, paper reward, T = 100 slots), for B parallel envs in
``--batches``: one jitted chunk of ``--chunk`` training iterations (each iteration = one
synchronised episode in each of the B envs, learning every slot) is timed (median of
``--repeats`` after a warm-up); reported are the compile time, episodes/s, env-steps/s
(slots x envs), the wall time of the paper's 5000 episodes of experience
(``ceil(5000 / B)`` iterations) and the peak RSS.

Usage::

    python benchmarks/baselines_throughput.py            # writes benchmarks/results/throughput/baselines.json
    python benchmarks/baselines_throughput.py --quick    # B = 256, one repeat: a smoke test
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, peak_rss_mib, print_table, timed, write_json  # noqa: E402

from jaxmec.agents import om_qlearning, qlearning  # noqa: E402
from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

PAPER_EPISODES = 5000


def bench(algo: str, env: UAVMecEnv, params, b: int, chunk: int, repeats: int) -> dict:
    """Time ``chunk`` iterations of ``algo`` with ``b`` envs; one result row."""
    if algo == "qlearning":
        built = qlearning.build(env, params, 10**9, qlearning.QLearningConfig(num_envs=b))
    else:
        built = om_qlearning.build(env, params, 10**9, om_qlearning.OMQLearningConfig(num_envs=b))
    state = built.init(jax.random.PRNGKey(0), params)
    run = jax.jit(built.make_chunk(chunk))
    t0 = time.perf_counter()
    compiled = run.lower(state, params).compile()
    compile_s = time.perf_counter() - t0
    box = {"state": state}

    def once() -> None:
        box["state"], m = compiled(box["state"], params)
        jax.block_until_ready(m)

    once()  # warm-up
    med, times = timed(once, repeats)
    eps = chunk * b / med
    iters = math.ceil(PAPER_EPISODES / b)
    return {
        "algo": algo,
        "num_envs": b,
        "chunk": chunk,
        "compile_s": round(compile_s, 2),
        "iteration_s": round(med / chunk, 3),
        "episodes_per_s": round(eps, 1),
        "env_steps_per_s": round(eps * env.config.episode_slots),
        "paper_iterations": iters,
        "paper_5000_episodes_s": round(iters * med / chunk, 2),
        "times_s": [round(t, 3) for t in times],
        "peak_rss_mib": round(peak_rss_mib(), 1),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trace", default="grid10")
    ap.add_argument("--uavs", type=int, default=5)
    ap.add_argument("--batches", type=int, nargs="+", default=[1024, 4096])
    ap.add_argument("--algos", nargs="+", default=["qlearning", "om-qlearning"], choices=["qlearning", "om-qlearning"])
    ap.add_argument("--chunk", type=int, default=1, help="iterations per timed jitted call")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "results" / "throughput" / "baselines.json"))
    args = ap.parse_args(argv)
    if args.quick:
        args.batches, args.repeats = [256], 1
    bank = load(default_trace_path(args.trace))
    env = UAVMecEnv(EnvConfig(num_uavs=args.uavs), bank)
    params = env.default_params()
    rows = []
    for algo in args.algos:
        for b in args.batches:
            rows.append(bench(algo, env, params, b, args.chunk, args.repeats))
            print(f"  {algo} B={b}: {rows[-1]['episodes_per_s']} episodes/s", flush=True)
    info = machine_info()
    print(
        f"\n{info['cpu']} ({info['cores']} cores), jax {info['versions'].get('jax')}, "
        f"trace {args.trace}, N = {args.uavs}, T = {env.config.episode_slots} slots, "
        f"{env.num_slots_m} vehicle slots"
    )
    print_table(
        rows,
        [
            "algo",
            "num_envs",
            "compile_s",
            "iteration_s",
            "episodes_per_s",
            "env_steps_per_s",
            "paper_iterations",
            "paper_5000_episodes_s",
        ],
    )
    out = write_json(
        args.out,
        {
            "benchmark": "baselines_throughput",
            "machine": info,
            "trace": args.trace,
            "num_uavs": args.uavs,
            "episode_slots": env.config.episode_slots,
            "rows": rows,
        },
    )
    print(f"\nwrote {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
