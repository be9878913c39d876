"""Train the tabular baselines briefly and compare every method on the same evaluation episodes.

``python examples/compare_baselines.py [--trace grid10] [--uavs 5] [--episodes 5000] [--num-envs 1024]``

Trains ``qlearning`` and ``om-qlearning`` for ``--episodes`` episodes of experience
(``ceil(episodes / num_envs)`` iterations of ``num_envs`` synchronised episodes, paper
hyper-parameters), then evaluates ``random``, ``static``, ``greedy``, both learners (deterministic: the
argmax of their tables), the sequential ``oracle`` and BS only on the same ``--eval-envs`` episodes
(:func:`jaxmec.experiment.evaluate.evaluate_policies`, one replicate), and prints mean MOS,
offloading, UAVs offloading, outage and the share of the oracle's MOS gain over BS only: a quick
side-by-side of the baselines described in docs/baselines.md.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax

from jaxmec.agents import om_qlearning as om
from jaxmec.agents import qlearning as ql
from jaxmec.agents.reference import make_policy
from jaxmec.agents.tabular import iterations_for
from jaxmec.experiment.evaluate import add_oracle_references, evaluate_policies
from jaxmec.sim.config import REWARDS, EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.traces.scenarios import load_scenario

COLUMNS = ("mean_mos", "offloading_rate", "uavs_offloading", "outage_share", "share_of_oracle_gain")


def main(argv: list[str] | None = None) -> int:
    """Run the comparison (see the module docstring); returns the exit status."""
    ap = argparse.ArgumentParser(description="Train the tabular baselines and compare all methods.")
    ap.add_argument("--trace", default="grid10", help="scenario (default grid10)")
    ap.add_argument("--uavs", type=int, default=5, help="N (default 5)")
    ap.add_argument("--episodes", type=int, default=5000, help="training episodes of experience (default 5000)")
    ap.add_argument("--num-envs", type=int, default=1024, help="parallel envs of the learners (default 1024)")
    ap.add_argument("--eval-envs", type=int, default=16, help="evaluation episodes (default 16)")
    ap.add_argument("--reward", default="paper", choices=REWARDS, help="training reward (default paper)")
    ap.add_argument("--seed", type=int, default=0, help="PRNG seed (default 0)")
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args(argv)

    env = UAVMecEnv(EnvConfig(num_uavs=args.uavs, reward=args.reward), load_scenario(args.trace))
    params = env.default_params()
    iters = iterations_for(args.episodes, args.num_envs)
    k_ql, k_om, _ = jax.random.split(jax.random.PRNGKey(args.seed), 3)
    policies, train_info = {}, {}
    for name, mod, cfg, k in (
        ("qlearning", ql, ql.QLearningConfig(num_envs=args.num_envs), k_ql),
        ("om-qlearning", om, om.OMQLearningConfig(num_envs=args.num_envs), k_om),
    ):
        t0 = time.perf_counter()
        algo = mod.build(env, params, iters * args.num_envs * env.config.episode_slots, cfg)
        state, m = jax.jit(algo.make_chunk(iters))(algo.init(k, params), params)
        jax.block_until_ready(m)
        train_info[name] = {
            "iterations": iters,
            "episodes": iters * args.num_envs,
            "wall_s_incl_compile": round(time.perf_counter() - t0, 2),
            "train_mean_mos_first": float(m["mean_mos"][0]),
            "train_mean_mos_last": float(m["mean_mos"][-1]),
        }
        policies[name] = (algo.policy, [state])
        print(f"trained {name}: {train_info[name]}", flush=True)
    for p in ("random", "static", "greedy"):
        policies[p] = (make_policy(env.config, p), [None])
    t0 = time.perf_counter()
    res = evaluate_policies(env, params, policies, args.eval_envs, args.seed)
    add_oracle_references(env, params, res, args.eval_envs, args.seed, 1)
    eval_s = time.perf_counter() - t0
    order = ["bs_only", "random", "static", "greedy", "qlearning", "om-qlearning", "lookahead", "oracle"]
    print(
        f"\n{args.trace}, N = {args.uavs}, {args.eval_envs} evaluation episodes of {env.config.episode_slots} "
        f"slots, deployment {env.config.deployment}; training {args.episodes} episodes "
        f"({iters} iterations x {args.num_envs} envs); evaluation {eval_s:.1f} s"
    )
    print(f"{'method':<14}" + "".join(f"{c:>22}" for c in COLUMNS))
    for name in order:
        print(f"{name:<14}" + "".join(f"{res[name][c]['mean']:>22.4f}" for c in COLUMNS))
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "train": train_info, "results": res}, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
