"""End-to-end training throughput of jaxmec's jitted PPO vs a per-step Python loop.

Usage::

    python benchmarks/train_throughput.py [--scenario grid10] [--seeds 1] [--out FILE.json]

Figures (env-steps/s = env slots per second, all seeds counted):

* ``jitted``: the runner's chunk (rollout + GAE + epochs, ``K`` updates in one
  jitted call, seeds vmapped) at the default TrainConfig sizes;
* ``jitted_rollout_only``: the same chunk with no gradient epochs (to split
  the time into acting and learning);
* ``python_loop``: the classic trainer shape: Python loop over slots, each slot
  one jitted policy call (the same network) and one jitted ``env.step`` for a
  single env (``B = 1``), plus the PPO learning cost of the same samples
  (measured from the jitted update, so the ratio isolates the loop/dispatch
  overhead and the vectorisation);
* the paper's run length (5000 episodes x 100 slots per seed) in minutes at
  the jitted rate.

Prints a table and writes a JSON with machine info, versions and every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import numpy as np

from jaxmec.algorithms import SEED_AXIS
from jaxmec.runner import build_env, init_states, make_algorithm, versions
from jaxmec.train_config import TrainConfig, from_dict, to_dict


def time_chunk(cfg: TrainConfig, repeats: int) -> dict:
    env, params = build_env(cfg)
    algo = make_algorithm(cfg, env, params)
    k = cfg.updates_per_chunk
    chunk = jax.jit(jax.vmap(algo.make_chunk(k), in_axes=(0, None), axis_name=SEED_AXIS))
    state = init_states(cfg, algo, params)
    t0 = time.perf_counter()
    state, m = chunk(state, params)
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, m = chunk(state, params)
        jax.block_until_ready(m)
        times.append(time.perf_counter() - t0)
    steps = k * algo.steps_per_update * cfg.num_seeds
    med = float(np.median(times))
    return {"sps": steps / med, "chunk_s": med, "steps_per_chunk": steps,
            "first_call_s": compile_s, "describe": algo.describe, "times_s": times}


def python_loop_sps(cfg: TrainConfig, slots: int) -> float:
    """Per-step Python loop, one env: jitted policy call + jitted env.step per slot."""
    from jaxmec.gat import init_params
    from jaxmec.ppo import build_network

    env, params = build_env(cfg)
    net = build_network(env.num_actions, cfg.network, cfg.algo == "magcdrl")
    key = jax.random.PRNGKey(0)
    obs, state = jax.jit(env.reset)(key, params)
    p = init_params(net, key, obs)

    @jax.jit
    def policy(p, obs, k):
        logits, value = net.apply_obs(p, obs)
        a = jax.random.categorical(k, logits)
        return a, value, jax.nn.log_softmax(logits)

    step = jax.jit(env.step)
    buf = []
    for i in range(slots + 20):
        if i == 20:
            t0 = time.perf_counter()
        key, k1, k2 = jax.random.split(key, 3)
        a, v, lp = policy(p, obs, k1)
        obs, state, r, term, trunc, info = step(k2, state, a, params)
        buf.append((obs, a, v, r))  # what a trainer keeps
    jax.block_until_ready(obs)
    return slots / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="grid10")
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--loop-slots", type=int, default=300)
    ap.add_argument("--out", default="benchmarks/results/train_throughput.json")
    ap.add_argument("--set", action="append", default=[], help="config overrides (KEY=VALUE)")
    args = ap.parse_args()
    from jaxmec.train_config import merge, parse_set

    base = merge({"scenario": args.scenario, "num_seeds": args.seeds, "updates_per_chunk": 2,
                  "total_steps": 10**9}, parse_set(args.set))
    cfg = from_dict(base)
    res: dict = {"config": to_dict(cfg), "versions": versions(),
                 "xla_flags": os.environ.get("XLA_FLAGS", ""),
                 "load_average": os.getloadavg()}
    res["jitted"] = time_chunk(cfg, args.repeats)
    ro = from_dict(merge(base, {"ppo": {"update_epochs": 1}}))
    res["jitted_one_epoch"] = time_chunk(ro, args.repeats)
    # Learning cost per env slot (jitted), from the 2-epoch vs 1-epoch difference.
    per_step_total = 1.0 / res["jitted"]["sps"]
    per_epoch = per_step_total - 1.0 / res["jitted_one_epoch"]["sps"]
    rollout = max(per_step_total - cfg.ppo.update_epochs * per_epoch, 1e-12)
    learn = per_step_total - rollout
    res["split_s_per_env_step"] = {"rollout": rollout, "learning": learn}
    loop_act = python_loop_sps(cfg, args.loop_slots)
    res["python_loop_acting_sps"] = loop_act
    res["python_loop"] = {"sps": 1.0 / (1.0 / loop_act + learn)}
    res["ratio_jitted_over_python_loop"] = res["jitted"]["sps"] / res["python_loop"]["sps"]
    paper_steps = 5000 * 100
    res["paper_run_minutes_per_seed"] = paper_steps / (res["jitted"]["sps"] / cfg.num_seeds) / 60
    res["paper_run_minutes_per_seed_python_loop"] = paper_steps / res["python_loop"]["sps"] / 60
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2, default=float) + "\n")
    d = res["jitted"]["describe"]
    print(f"network: {d['parameters']} parameters, {d['flops_per_agent_forward']} FLOP/agent fwd")
    print(f"{'pipeline':<42}{'env-steps/s':>14}")
    print(f"{'jitted PPO (end to end, ' + str(cfg.num_seeds) + ' seed(s))':<42}"
          f"{res['jitted']['sps']:>14,.0f}")
    print(f"{'  of which rollout / learning (s per 1M steps)':<42}"
          f"{rollout * 1e6:>7.1f} / {learn * 1e6:.1f}")
    print(f"{'python loop (B=1, per-step calls) + same learning':<42}"
          f"{res['python_loop']['sps']:>14,.0f}")
    print(f"{'ratio':<42}{res['ratio_jitted_over_python_loop']:>14.1f}x")
    print(f"paper run (5000 x 100 slots) per seed: {res['paper_run_minutes_per_seed']:.1f} min "
          f"jitted, {res['paper_run_minutes_per_seed_python_loop']:.1f} min python loop")
    print(f"load average during the run: {res['load_average']}; wrote {args.out}")


if __name__ == "__main__":
    main()
