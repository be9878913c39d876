"""Train the tabular baselines briefly and compare every method on the same evaluation episodes.

``python -m jaxmec.baselines.compare [--trace grid10] [--uavs 5] [--episodes 5000] [--num-envs 1024]``

Trains ``qlearning`` and ``om-qlearning`` for ``--episodes`` episodes of experience
(``ceil(episodes / num_envs)`` iterations of ``num_envs`` synchronised episodes, paper
hyper-parameters), then evaluates ``random``, ``static``, ``greedy``, both learners
(greedy on their tables), the greedy-sequential ``oracle`` and ``bs-only`` on the same
``--eval-envs`` episodes (trace seed, start frame and initial deployment from one key), and
prints mean MOS, offloading, UAVs offloading, outage and the share of the oracle's MOS gain
over BS only. This is what docs/baselines.md's numbers come from.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from jaxmec.baselines import common, oracle, policies
from jaxmec.baselines import om_qlearning as om
from jaxmec.baselines import qlearning as ql
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.traces import default_trace_path, load

COLUMNS = ("mean_mos", "offloading_rate", "uavs_offloading", "outage_share", "share_of_oracle_gain")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description="Train the tabular baselines and compare all methods.")
    ap.add_argument("--trace", default="grid10")
    ap.add_argument("--uavs", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=5000, help="training episodes of experience (paper: 5000)")
    ap.add_argument("--num-envs", type=int, default=1024)
    ap.add_argument("--eval-envs", type=int, default=16)
    ap.add_argument("--reward", default="paper", choices=["paper", "mos", "monitoring"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    env = UAVMecEnv(EnvConfig(num_uavs=args.uavs, reward=args.reward), load(default_trace_path(args.trace)))
    params = env.default_params()
    iters = common.iterations_for(args.episodes, args.num_envs)
    key = jax.random.PRNGKey(args.seed)
    k_ql, k_om, k_eval = jax.random.split(key, 3)
    methods = {}
    train_info = {}
    for name, mod, cfg, k in (
        ("qlearning", ql, ql.QLearningConfig(num_envs=args.num_envs), k_ql),
        ("om-qlearning", om, om.OMQLearningConfig(num_envs=args.num_envs), k_om),
    ):
        t0 = time.perf_counter()
        state = mod.make_init(env, cfg)(k, params)
        state, m = jax.jit(mod.make_update_chunk(env, cfg, iters))(state, params)
        jax.block_until_ready(m)
        train_info[name] = {"iterations": iters, "episodes": iters * args.num_envs,
                            "wall_s_incl_compile": round(time.perf_counter() - t0, 2),
                            "train_mean_mos_first": float(m["mean_mos"][0]),
                            "train_mean_mos_last": float(m["mean_mos"][-1])}
        methods[name] = (mod.make_act(env, cfg), state)
        print(f"trained {name}: {train_info[name]}", flush=True)
    for p in ("random", "static", "greedy"):
        cfg = policies.PolicyConfig(p)
        methods[p] = (policies.make_act(env, cfg, params), None)
    t0 = time.perf_counter()
    res = oracle.evaluate_methods(env, params, k_eval, methods, args.eval_envs)
    eval_s = time.perf_counter() - t0
    order = ["bs-only", "random", "static", "greedy", "qlearning", "om-qlearning", "oracle"]
    print(f"\n{args.trace}, N = {args.uavs}, {args.eval_envs} evaluation episodes of {env.config.episode_slots} "
          f"slots, deployment {env.config.deployment}; training {args.episodes} episodes "
          f"({iters} iterations x {args.num_envs} envs); evaluation {eval_s:.1f} s")
    print(f"{'method':<14}" + "".join(f"{c:>22}" for c in COLUMNS))
    for name in order:
        print(f"{name:<14}" + "".join(f"{res[name][c]:>22.4f}" for c in COLUMNS))
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "train": train_info, "results": res}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
