"""Env-steps/s of jaxmec seen from PyTorch: the batched TorchRL env against the native JAX env and PettingZoo.

One env-step = one slot of one env, all N UAVs acting with uniformly random legal moves, full observations.
In ONE process, the cases interleaved round by round (``--rounds``; each figure is the median round):

* ``torchrl``: `jaxmec.compat.torchrl` with ``batch_size`` B, driven as TorchRL's collectors drive an env: a
  random legal action from the masked action spec (``env.rand_action``, in torch), then
  ``env.step_and_maybe_reset`` (one jitted step of the B envs; the done envs reset through ``"_reset"``); every
  output a torch tensor (DLPack views of JAX's buffers);
* ``jax-step_batch``: the native env, ``UAVMecEnv.step_batch`` (automatic reset) with random legal moves drawn
  in JAX, one jitted call per slot from a Python loop, returning the same outputs (flat observations, masks,
  rewards, flags, metrics): the adapter's overhead is the gap between these two rows;
* ``jax-scan``: the same slots in one jitted ``lax.scan`` (as ``env_throughput.py``'s ``jax`` rows), every
  output reduced so that nothing is dead code;
* ``pettingzoo``: `jaxmec.compat.pettingzoo` (one env, B = 1), stepped in a Python loop with NumPy actions
  drawn from ``infos[agent]["action_mask"]``, reset when the episode ends (skipped, with a note, when the
  module is not there).

Usage::

    python benchmarks/torch_reach.py            # writes benchmarks/results/throughput/torch_reach.json
    python benchmarks/torch_reach.py --quick    # B = 64, one round: a smoke test
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, print_table, write_json  # noqa: E402

from jaxmec.compat import torchrl as jt  # noqa: E402
from jaxmec.compat.base import flat_observation  # noqa: E402

SLOTS = 100  # slots per timed round (one episode: episode_slots = SLOTS, so every round crosses one reset)


def legal_random(key: jax.Array, mask: jax.Array) -> jax.Array:
    """``[..., N]`` uniformly random legal actions of ``mask [..., N, A]``."""
    return jax.random.categorical(key, jnp.where(mask, 0.0, -jnp.inf)).astype(jnp.int32)


def torchrl_case(b: int, seed: int):
    """``run()`` plays SLOTS slots of the TorchRL env with B envs; the env is reset and compiled here."""
    env = jt.make("grid10", batch_size=b, seed=seed, episode_slots=SLOTS)
    torch.manual_seed(seed)
    td = env.reset()
    state = {"td": td}

    def run() -> None:
        td = state["td"]
        for _ in range(SLOTS):
            td = env.rand_action(td)
            _, td = env.step_and_maybe_reset(td)
        state["td"] = td

    run()  # compiles the step and the reset
    return run, env


def jax_step_batch_case(env: jt.JaxmecTorchRLEnv, seed: int):
    """``run()`` plays SLOTS slots of the native env's ``step_batch``, one jitted call per slot."""
    native, params, b = env.env, env.params, env.num_envs

    @jax.jit
    def slot(key, state, mask):
        key, ka, ks = jax.random.split(key, 3)
        obs, state, rew, term, trunc, info = native.step_batch(
            jax.random.split(ks, b), state, legal_random(ka, mask), params
        )
        return key, state, obs.action_mask, (flat_observation(obs), rew, term | trunc, info["mean_mos"])

    key = jax.random.PRNGKey(seed)
    obs, st = jax.jit(jax.vmap(native.reset, in_axes=(0, None)))(jax.random.split(key, b), params)
    carry = {"key": key, "state": st, "mask": obs.action_mask}

    def run() -> None:
        key, st, mask = carry["key"], carry["state"], carry["mask"]
        for _ in range(SLOTS):
            key, st, mask, out = slot(key, st, mask)
        jax.block_until_ready(out)
        carry.update(key=key, state=st, mask=mask)

    run()
    return run


def jax_scan_case(env: jt.JaxmecTorchRLEnv, seed: int):
    """``run()`` plays SLOTS slots of ``step_batch`` in one jitted ``lax.scan``, every output reduced."""
    native, params, b = env.env, env.params, env.num_envs

    @jax.jit
    def rollout(key):
        k0, k1 = jax.random.split(key)
        obs, st = jax.vmap(native.reset, in_axes=(0, None))(jax.random.split(k0, b), params)

        def body(c, k):
            st, mask = c
            ka, ks = jax.random.split(k)
            obs, st, rew, _, _, info = native.step_batch(jax.random.split(ks, b), st, legal_random(ka, mask), params)
            return (st, obs.action_mask), rew.sum() + info["mean_mos"].sum() + flat_observation(obs).sum()

        _, out = jax.lax.scan(body, (st, obs.action_mask), jax.random.split(k1, SLOTS))
        return out.sum()

    keys = iter(jax.random.split(jax.random.PRNGKey(seed), 1000))

    def run() -> None:
        jax.block_until_ready(rollout(next(keys)))

    run()
    return run


def pettingzoo_case(steps: int, seed: int):
    """``run()`` plays ``steps`` slots of the PettingZoo env (B = 1); None with a note when it is absent."""
    try:
        pz = importlib.import_module("jaxmec.compat.pettingzoo")
    except ImportError as exc:
        return None, f"jaxmec.compat.pettingzoo is not importable ({exc}): the pettingzoo row is skipped"
    env = pz.make("grid10", episode_slots=SLOTS)
    rng = np.random.default_rng(seed)
    state = {}
    state["obs"], state["infos"] = env.reset(seed=seed)

    def run() -> None:
        infos = state["infos"]
        for _ in range(steps):
            acts = {a: int(rng.choice(np.flatnonzero(infos[a]["action_mask"]))) for a in env.agents}
            _, _, _, _, infos = env.step(acts)
            if not env.agents:
                _, infos = env.reset(seed=int(rng.integers(1 << 30)))
        state["infos"] = infos

    run()
    return run, None


def build_cases(batches: list[int], pz_steps: int) -> tuple[dict[tuple[str, int], tuple], str | None]:
    """Every case, compiled and warmed up: ``(pipeline, B) -> (run, env-steps per run)``; a note if one is skipped."""
    cases: dict[tuple[str, int], tuple] = {}
    for b in batches:
        t0 = time.perf_counter()
        run, env = torchrl_case(b, 0)
        cases["torchrl", b] = (run, b * SLOTS)
        cases["jax-step_batch", b] = (jax_step_batch_case(env, 0), b * SLOTS)
        cases["jax-scan", b] = (jax_scan_case(env, 0), b * SLOTS)
        print(f"  B={b}: compiled and warmed up in {time.perf_counter() - t0:.1f} s", flush=True)
    pz_run, note = pettingzoo_case(pz_steps, 0)
    if pz_run is None:
        print(f"  note: {note}", flush=True)
    else:
        cases["pettingzoo", 1] = (pz_run, pz_steps)
    return cases, note


def timed_rows(cases: dict[tuple[str, int], tuple], rounds: int) -> list[dict[str, Any]]:
    """Time the cases interleaved over ``rounds`` rounds; a row per case (median round) with its ratio."""
    times: dict[tuple[str, int], list[float]] = {k: [] for k in cases}
    for r in range(rounds):
        for k, (run, _) in cases.items():
            t0 = time.perf_counter()
            run()
            times[k].append(time.perf_counter() - t0)
        print(f"  round {r + 1}/{rounds} done", flush=True)
    rows = []
    for (pipeline, b), (_, steps) in cases.items():
        med = statistics.median(times[pipeline, b])
        rows.append({"pipeline": pipeline, "B": b, "env_steps_per_s": round(steps / med), "seconds_per_round": med})
    for row in rows:
        ref = next(r for r in rows if r["B"] == row["B"] and r["pipeline"] in ("jax-step_batch", "pettingzoo"))
        row["x_vs_jax_step_batch"] = round(row["env_steps_per_s"] / ref["env_steps_per_s"], 3)
        row["seconds_per_round"] = round(row["seconds_per_round"], 4)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--batches", type=int, nargs="+", default=[256, 4096], help="envs B of the batched rows")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved timed rounds (median)")
    ap.add_argument("--pz-steps", type=int, default=300, help="PettingZoo slots per round")
    ap.add_argument("--torch-threads", type=int, default=1, help="torch.set_num_threads")
    ap.add_argument("--quick", action="store_true", help="B = 64, one round: a smoke test")
    ap.add_argument(
        "-o", "--output", default=str(Path(__file__).parent / "results" / "throughput" / "torch_reach.json")
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.batches, args.rounds, args.pz_steps = [64], 1, 50
    # torch's intra-op threads beside XLA's on 2 cores slow both by up to 10x (tests/test_torchrl.py): torch
    # only draws the actions and builds TensorDicts here, on one thread.
    torch.set_num_threads(args.torch_threads)
    t_start = time.perf_counter()
    load_before = machine_info()["load_average_1_5_15min"]
    cases, note = build_cases(args.batches, args.pz_steps)
    rows = timed_rows(cases, args.rounds)
    print()
    print_table(rows, ["pipeline", "B", "env_steps_per_s", "x_vs_jax_step_batch", "seconds_per_round"])
    payload = {
        "benchmark": "torch_reach",
        "machine": machine_info(),
        "load_average_before": load_before,
        "command": " ".join(["python", "benchmarks/torch_reach.py", *(argv if argv is not None else sys.argv[1:])]),
        "setup": {
            "scenario": "grid10",
            "num_uavs": 5,
            "episode_slots": SLOTS,
            "slots_per_round": SLOTS,
            "rounds": args.rounds,
            "torch_threads": args.torch_threads,
            "actions": "uniformly random legal moves (torchrl: the masked action spec, in torch; jax: in the "
            "jitted call; pettingzoo: NumPy from infos[agent]['action_mask'])",
            "observation": "full, flat [N, D] per env (D = 590)",
            "x_vs_jax_step_batch": "over the jax-step_batch row of the same B (pettingzoo: 1)",
            "notes": [] if note is None else [note],
        },
        "rows": rows,
        "wall_s": round(time.perf_counter() - t_start, 1),
    }
    out = write_json(args.output, payload)
    print(f"\nwrote {out} ({payload['wall_s']} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
