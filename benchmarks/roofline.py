"""Roofline of one env-step: XLA's FLOPs, transcendentals and bytes against what the 2 cores do.

Measures the machine (FP32 matmul, streaming bandwidth, exp/log rate), then per part and env-step:
``compiled.cost_analysis()``, the time (median of 3 after a warm-up, parts timed round-robin), the
achieved rates, flop/byte and the bound ``max(flops / peak, bytes / bandwidth, transcendentals / rate)``.
Env parts: ``B`` envs, N = 5, M = 100 (grid10's first 100 slots), 100 slots in one jitted ``lax.scan``:

* ``physics``: ``lattice.move`` + ``physics.simulate_slot`` vmapped over B;
* ``physics+observation``: plus ``observation.observe`` (every field reduced);
* ``full step``: ``UAVMecEnv.step_batch`` (reward, auto-reset), every observation field reduced;
* ``learner`` (default training config, 4 seeds vmapped, random observations, no loops): ``policy fwd``
  over one rollout (64 envs x 25 slots per seed), ``minibatch grad+Adam`` (8 envs x 25 slots per seed,
  the PPO loss re-stated from public helpers); and the real training chunk timed as is, without
  imitation and without epochs (the differences split off the DAgger expert's labels and the learning).

Usage::

    python benchmarks/roofline.py [-o PATH] [--batch 4096] [--quick]

Prints a markdown table for docs/performance.md and writes JSON (default
``benchmarks/results/throughput/roofline.json``). ``--quick``: B = 256, 10 slots, a smoke test.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import optax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, print_table, timed, write_json  # noqa: E402

from jaxmec.agents.ppo import build_network, make_optimizer, num_updates_for  # noqa: E402
from jaxmec.agents.ppo_loss import action_log_prob, entropy  # noqa: E402
from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.experiment.experiment import Experiment  # noqa: E402
from jaxmec.experiment.loop import jit_chunk  # noqa: E402
from jaxmec.gat import init_params  # noqa: E402
from jaxmec.sim import lattice, observation, physics  # noqa: E402
from jaxmec.sim.params import map_view  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

KEYS = ("flops", "transcendentals", "bytes accessed")


def cost(compiled: Any) -> dict[str, float]:
    """flops, transcendentals, bytes accessed of a compiled program (a dict, or a list of dicts)."""
    ca = compiled.cost_analysis()
    ca = ca[0] if isinstance(ca, list | tuple) else ca
    return {k: float(ca.get(k, 0.0) or 0.0) for k in KEYS}


def run_time(compiled: Callable[..., Any], *args: Any, repeats: int = 3) -> float:
    """Median seconds of ``compiled(*args)`` after one warm-up call."""
    jax.block_until_ready(compiled(*args))
    return timed(lambda: jax.block_until_ready(compiled(*args)), repeats)[0]


def time_jobs(rows: list[dict[str, Any]], repeats: int = 3) -> None:
    """Time every row's ``job`` (compiled, args, env-steps per call) round-robin, so that load from other
    processes drifts over all parts alike: median wall time, and process CPU time / wall time (2 = both cores)."""
    jobs = [r.pop("job") for r in rows]
    walls, cpus = [[] for _ in jobs], [[] for _ in jobs]
    for fn, args, _ in jobs:
        jax.block_until_ready(fn(*args))  # warm-up
    for _ in range(repeats):
        for i, (fn, args, _) in enumerate(jobs):
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(fn(*args))
            walls[i].append(time.perf_counter() - t0)
            cpus[i].append(time.process_time() - c0)
    for r, (_, _, steps), w, c in zip(rows, jobs, walls, cpus, strict=True):
        sec = statistics.median(w)
        r.update(s_per_call=sec, us_per_step=sec / steps * 1e6, times_s=w, cpu_over_wall=sum(c) / sum(w))


def measure_machine(quick: bool) -> dict[str, float]:
    """Matmul GFLOP/s, streaming GB/s (read + write) and exp/log elements/s on this machine."""
    n = 1024 if quick else 2048
    a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
    gflops = 2 * n**3 / run_time(jax.jit(jnp.dot).lower(a, a).compile(), a, a) / 1e9

    def per_iter(step: Callable[[jax.Array], jax.Array], x: jax.Array) -> float:
        # A while loop with a run-time trip count (XLA would unroll a short fixed one and fuse the iterations);
        # the slope between 2 and n iterations (n sized for ~0.3 s) removes the call, first copy and final sum.
        prog = jax.jit(lambda x, n: jax.lax.fori_loop(0, n, lambda _, c: step(c), x).sum()).lower(x, 2).compile()
        t2 = run_time(prog, x, jnp.int32(2))
        est = max((run_time(prog, x, jnp.int32(10)) - t2) / 8, 1e-6)
        n = 2 + int(min(max(0.3 / est, 8), 4000))
        return max(run_time(prog, x, jnp.int32(n)) - t2, 1e-9) / (n - 2)

    big, x = jnp.ones(((5 if quick else 50) * 2**20,), jnp.float32), jnp.ones((2**22,), jnp.float32)  # 210 MB, 17 MB
    gbs = 2 * big.nbytes / per_iter(lambda c: c * 0.999 + 0.5, big) / 1e9
    # exp(b log x), the physics' pattern: 2 transcendentals per element (longer chains measured slower).
    trans = 2 * x.size / per_iter(lambda c: jnp.log(jnp.exp(c) * 0.5 + 1.0), x)
    sqrt_rate = 4 * x.size / per_iter(lambda c: jnp.sqrt(jnp.sqrt(jnp.sqrt(jnp.sqrt(c) + 1) + 1) + 1) + 1, x)
    return {
        "matmul_gflops": gflops,
        "matmul_n": n,
        "bandwidth_gbs": gbs,
        "stream_mb": big.nbytes / 1e6,
        "transcendentals_per_s": trans,
        "sqrt_per_s": sqrt_rate,
    }


def make_env(b: int, slots: int) -> tuple[UAVMecEnv, Any, Any]:
    """grid10 cut to M = 100, N = 5, episodes of ``slots`` slots; ``(env, params, reset state [B])``."""
    bank, m = load(default_trace_path("grid10")), 100  # as benchmarks/env_throughput.py's slice_slots
    bank = bank.replace(
        positions=bank.positions[:, :, :m],
        present=bank.present[:, :, :m],
        speeds=bank.speeds[:, :, :m],
        vehicle_ids=bank.vehicle_ids[:, :, :m],
    )
    env = UAVMecEnv(EnvConfig(num_uavs=5, episode_slots=slots), bank)
    params = env.default_params()
    _, state = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(jax.random.split(jax.random.PRNGKey(0), b), params)
    return env, params, state


def consume(obs: Any) -> jax.Array:
    """The sum of every observation field (so that none is dead code)."""
    return sum(jnp.sum(x.astype(jnp.float32)) for x in jax.tree.leaves(obs))


def env_body(env: UAVMecEnv, params: Any, b: int, part: str) -> Callable[[Any, jax.Array], tuple[Any, jax.Array]]:
    """One slot of ``part`` for ``b`` envs: ``(state, key) -> (state, scalar)``, random actions."""
    cfg = env.config
    sim = jax.vmap(functools.partial(physics.simulate_slot, cfg), in_axes=(0, 0, 0, 0, None))

    def body(state: Any, k: jax.Array) -> tuple[Any, jax.Array]:
        ka, ks = jax.random.split(k)
        acts = jax.random.randint(ka, (b, env.num_agents), 0, env.num_actions)
        keys = jax.random.split(ks, b)
        if part in ("full step", "step_env"):  # step_env: the same without the auto-reset cond
            step = env.step_batch if part == "full step" else jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
            obs, state, r, _, _, info = step(keys, state, acts, params)
            return state, r.sum() + info["mean_mos"].sum() + consume(obs)
        cell, t = lattice.move(cfg, state.uav_cell, acts), state.t + 1
        res = sim(keys, cell, state.trace_seed, state.start_frame + t, params)
        out = res.metrics["mean_mos"].sum()
        if part == "physics+observation":
            see = lambda r, c, tt, s: observation.observe(cfg, r, c, tt, map_view(params, s))  # noqa: E731
            out = out + consume(jax.vmap(see)(res, cell, t, state.trace_seed))
        return state.replace(uav_cell=cell, t=t), out

    return body


def scan_program(body: Callable[..., Any], state: Any, slots: int) -> Any:
    """``body`` over ``slots`` slots in one jitted ``lax.scan`` (state an argument), compiled."""
    fn = jax.jit(lambda s, k: jax.lax.scan(body, s, jax.random.split(k, slots))[1].sum())
    return fn.lower(state, jax.random.PRNGKey(1)).compile()


def env_rows(b: int, slots: int) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The three env parts, and the scan trip-count check (``slots`` vs ``slots // 10``)."""
    env, params, state = make_env(b, slots)
    key = jax.random.PRNGKey(2)
    short = scan_program(env_body(env, params, b, "physics"), state, max(slots // 10, 2))
    rows, check = [], {}
    for part in ("physics", "physics+observation", "full step"):
        t0 = time.perf_counter()
        prog = scan_program(env_body(env, params, b, part), state, slots)
        compile_s = time.perf_counter() - t0
        ca = cost(prog)
        if part == "physics":  # same flops for the long and the short scan: the body is counted once
            ratio = ca["flops"] / max(cost(short)["flops"], 1.0)
            check = {
                "flops_ratio_long_over_short": ratio,
                "slots": [slots, max(slots // 10, 2)],
                "body_once": abs(ratio - 1.0) < 0.05,
                "treatment": "loop body counted once (trip count ignored)"
                if abs(ratio - 1.0) < 0.05
                else "multiplied by the trip count",
            }
        per, note = (b if check["body_once"] else b * slots), ""
        if part == "full step":  # cost_analysis takes a cond as its costliest branch: the reset, every slot
            bare = cost(scan_program(env_body(env, params, b, "step_env"), state, slots))
            ca = {k: bare[k] + (ca[k] - bare[k]) / slots for k in KEYS}
            note = "reset branch counted once per episode"
        rows.append(
            {
                "part": part,
                "B": b,
                "compile_s": round(compile_s, 2),
                "note": note,
                "job": (prog, (state, key), b * slots),
                **{k: ca[k] / per for k in KEYS},
            }
        )
    return rows, check


def learner_rows(quick: bool) -> list[dict[str, Any]]:
    """Policy forward over a rollout, one minibatch gradient step, and the chunk split (real trainer)."""
    cfg = train_config({"total_steps": 10**9, "updates_per_chunk": 1 if quick else 4})
    pc, s = cfg.ppo, cfg.num_seeds
    exp = Experiment.build(cfg)
    env = exp.env  # the full grid10 bank (the network does not see M)
    net = build_network(env.num_actions, cfg.network, cfg.algo == "magcdrl")
    tx = make_optimizer(pc, num_updates_for(cfg.total_steps, pc))
    obs1, _ = jax.eval_shape(env.reset, jax.random.PRNGKey(0), exp.env_params)
    t, b, mb = pc.num_steps, pc.num_envs, pc.num_envs // pc.num_minibatches

    def fake(sd: Any, i: int) -> jax.Array:  # leaves [S, T, B, ...] shaped like sd: uniform, masks all True
        shape = (s, t, b, *sd.shape)
        return (
            jnp.ones(shape, bool)
            if sd.dtype == jnp.bool_
            else jax.random.uniform(jax.random.PRNGKey(i), shape).astype(sd.dtype)
        )

    leaves, tree = jax.tree.flatten(obs1)
    obs = jax.tree.unflatten(tree, [fake(sd, i) for i, sd in enumerate(leaves)])
    ks = jax.random.split(jax.random.PRNGKey(99), 4)
    a = jax.random.randint(ks[0], (s, t, b, env.num_agents), 0, env.num_actions)
    data = (
        obs,
        a,
        jnp.full(a.shape, -2.0),
        jax.random.normal(ks[1], a.shape),
        jax.random.normal(ks[2], a.shape),
        (a + 1) % env.num_actions,
    )
    p0 = jax.vmap(lambda k: init_params(net, k, jax.tree.map(lambda x: x[0, 0], obs)))(jax.random.split(ks[3], s))
    opt0 = jax.vmap(tx.init)(p0)

    def fwd(p: Any, o: Any) -> jax.Array:  # one seed: the network over a whole rollout's observations
        return sum(x.sum() for x in net.apply_obs(p, o))

    def loss(p: Any, d: tuple) -> jax.Array:  # PPO's clipped loss + imitation term (jaxmec.agents.ppo)
        o, act, old_lp, ad, tg, expert = d
        logits, v = net.apply_obs(p, o)
        logp_all = jax.nn.log_softmax(logits, axis=-1)
        ad = (ad - ad.mean()) / (ad.std() + 1e-8)
        ratio = jnp.exp(action_log_prob(logp_all, act) - old_lp)
        pg = -jnp.mean(jnp.minimum(ratio * ad, jnp.clip(ratio, 1 - pc.clip_eps, 1 + pc.clip_eps) * ad))
        total = pg + pc.vf_coef * 0.5 * jnp.mean((v - tg) ** 2) - pc.ent_coef * jnp.mean(entropy(logits))
        return total - pc.imitation_coef * jnp.mean(action_log_prob(logp_all, expert))

    def grad_step(p: Any, o: Any, d: tuple) -> jax.Array:  # one seed, one minibatch: gradient + Adam
        val, g = jax.value_and_grad(loss)(p, d)
        up, o = tx.update(g, o, p)
        return val + sum(x.sum() for x in jax.tree.leaves(optax.apply_updates(p, up)))

    # Straight-line programs (no loop): cost_analysis is exact, no trip-count question.
    mb_data = jax.tree.map(lambda x: x[:, :, :mb], data)
    progs = {
        "learner: policy fwd (rollout)": (jax.jit(jax.vmap(fwd)), (p0, obs), s * t * b),
        "learner: minibatch grad+Adam": (jax.jit(jax.vmap(grad_step)), (p0, opt0, mb_data), s * t * mb),
    }
    rows: list[dict[str, Any]] = []
    for part, (fn, args, steps) in progs.items():
        prog = fn.lower(*args).compile()
        rows.append(
            {
                "part": part,
                "B": steps,
                "note": "B = env-steps per call",
                "job": (prog, args, steps),
                **{k: v / steps for k, v in cost(prog).items()},
            }
        )
    # The real trainer (one device): the chunk, without imitation, without epochs. With epochs = 0 the DAgger
    # expert's labels are dead code too, so "chunk - rollout-only" would count them as learning.
    variants = {
        "train chunk (real, 1 device)": cfg,  # main() takes the last three rows in this order
        "  chunk without imitation": dataclasses.replace(cfg, ppo=dataclasses.replace(pc, imitation_coef=0.0)),
        "  chunk without epochs (rollout only)": dataclasses.replace(cfg, ppo=dataclasses.replace(pc, update_epochs=0)),
    }
    for name, c in variants.items():
        e = exp if c is cfg else Experiment.build(c)
        fn, st = jit_chunk(e.algo, c.updates_per_chunk, donate=False), e.init_state()
        rows.append(
            {
                "part": name,
                "B": s * b,
                "note": "timed only (nested loops)",
                "job": (fn, (st, e.env_params), c.updates_per_chunk * e.algo.steps_per_update * s),
            }
        )
    return rows


def roofline(row: dict[str, Any], m: dict[str, float]) -> dict[str, Any]:
    """Achieved rates, intensity, the bound per env-step and which resource sets it."""
    if "flops" not in row:
        return row
    sec = row["us_per_step"] * 1e-6
    bounds = {
        "flops": row["flops"] / (m["matmul_gflops"] * 1e9),
        "bytes": row["bytes accessed"] / (m["bandwidth_gbs"] * 1e9),
        "transcendentals": row["transcendentals"] / m["transcendentals_per_s"],
    }
    binding = max(bounds, key=bounds.__getitem__)
    return {
        **row,
        "gflops": row["flops"] / sec / 1e9,
        "gbs": row["bytes accessed"] / sec / 1e9,
        "flop_per_byte": row["flops"] / max(row["bytes accessed"], 1.0),
        "bound_us": bounds[binding] * 1e6,
        "bounds_us": {k: v * 1e6 for k, v in bounds.items()},
        "binding": binding,
        "measured_over_bound": sec / max(bounds[binding], 1e-15),
    }


def markdown(rows: list[dict[str, Any]]) -> str:
    """The table for docs/performance.md."""
    head = (
        "| part | B | kFLOP/step | k transc./step | KB/step | us/step | GFLOP/s | GB/s | flop/B "
        "| bound us/step | binding | measured/bound |\n|" + "---|" * 12
    )
    lines = [head]
    for r in rows:  # timed-only rows leave the cost columns empty
        if "flops" not in r:
            lines.append(f"| {r['part']} | {r['B']} | | | | {r['us_per_step']:.2f} | | | | | | |")
            continue
        lines.append(
            f"| {r['part']} | {r['B']} | {r['flops'] / 1e3:.1f} | {r['transcendentals'] / 1e3:.2f} "
            f"| {r['bytes accessed'] / 1e3:.1f} | {r['us_per_step']:.2f} | {r['gflops']:.1f} | {r['gbs']:.1f} "
            f"| {r['flop_per_byte']:.2f} | {r['bound_us']:.3f} | {r['binding']} "
            f"| {r['measured_over_bound']:.1f}x |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("-o", "--output", default=str(Path(__file__).parent / "results" / "throughput" / "roofline.json"))
    ap.add_argument("--batch", type=int, default=4096, help="vmapped envs B of the env parts")
    ap.add_argument("--quick", action="store_true", help="B = 256, 10 slots: a smoke test")
    args = ap.parse_args(argv)
    b, slots = (256, 10) if args.quick else (args.batch, 100)
    info = machine_info()
    m = measure_machine(args.quick)
    print(
        f"machine: {m['matmul_gflops']:.0f} GFLOP/s FP32 matmul ({m['matmul_n']}^3), {m['bandwidth_gbs']:.1f} GB/s "
        f"stream (read + write, {m['stream_mb']:.0f} MB), {m['transcendentals_per_s'] / 1e9:.2f} G exp/log per s, "
        f"{m['sqrt_per_s'] / 1e9:.2f} G sqrt per s; load average {info['load_average_1_5_15min']}",
        flush=True,
    )
    rows, check = env_rows(b, slots)
    rows += learner_rows(args.quick)
    print("compiled; timing every part round-robin", flush=True)
    time_jobs(rows)
    full, no_imitation, acting = (r["us_per_step"] for r in rows[-3:])
    for part, v in (
        ("  expert labels = chunk - without imitation", full - no_imitation),
        ("  learning = without imitation - rollout only", no_imitation - acting),
    ):
        rows.append({"part": part, "B": rows[-1]["B"], "us_per_step": v, "note": "difference of the two above"})
    rows = [roofline(r, m) for r in rows]
    print(
        f"\ncost_analysis and while loops: {check['treatment']} "
        f"(flops ratio {check['slots'][0]} / {check['slots'][1]} slots = {check['flops_ratio_long_over_short']:.3f})"
    )
    print(f"load average now {[round(x, 2) for x in os.getloadavg()]}\n")
    print(markdown(rows) + "\n")
    timed_rows = [
        {"env-steps/s": f"{1e6 / r['us_per_step']:,.0f}", "cpu/wall": f"{r['cpu_over_wall']:.2f}"}
        if "cpu_over_wall" in r
        else {}
        for r in rows
    ]
    cols = ["part", "env-steps/s", "cpu/wall", "flops bound us", "bytes bound us", "transcendentals bound us", "note"]
    print_table(
        [
            {**r, **t, **{f"{k} bound us": round(v, 3) for k, v in r.get("bounds_us", {}).items()}}
            for r, t in zip(rows, timed_rows, strict=True)
        ],
        cols,
    )
    payload = {
        "benchmark": "roofline",
        "machine": info,
        "measured_machine": m,
        "scan_trip_count": check,
        "setup": {
            "B": b,
            "slots_per_call": slots,
            "num_uavs": 5,
            "num_slots_m": 100,
            "trace": "grid10",
            "units": "per env-step (one slot of one env, N agents)",
        },
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "rows": rows,
    }
    print(f"\nwrote {write_json(args.output, payload)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
