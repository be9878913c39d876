"""What the difference rewards cost: the closed form (one top-2 pass) against the definition (N re-associations).

Usage::

    python benchmarks/difference_rewards_cost.py [--uavs 5,10] [--rounds 3] [--batch 256] [--no-train]
        [--out benchmarks/results/difference_rewards_cost.json]

Two measurements, every case of each interleaved over ``--rounds`` rounds in one process (the host drifts by
20-40% between processes, so only these in-process ratios are claimed):

* **env step**: ``UAVMecEnv.step_batch`` over ``--batch`` envs, 100 slots in one jitted scan, random actions,
  every observation field and the reward consumed (``env_throughput.py``'s rollout) with the team reward, with
  difference rewards by the definition (:func:`jaxmec.sim.physics.total_mos_without_each_uav_by_reassociation`)
  and with the closed form the env uses (:func:`jaxmec.sim.physics.total_mos_without_each_uav`);
* **training**: the runner's jitted, seed-vmapped training chunk as ``jaxmec train`` runs it (defaults, imitation
  off as in 70% of a run's updates; ``train_throughput.time_chunk``) with the definition and with the closed form.

The baseline is swapped in by rebinding ``physics.total_mos_without_each_uav`` while a program is traced; both
forms give the same rewards bit for bit (``tests/test_difference_rewards.py``).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import jax  # noqa: E402
import numpy as np  # noqa: E402
import train_throughput as tt  # noqa: E402  (sets the host devices before JAX starts)
from _common import finish_ab, traced_with  # noqa: E402
from env_throughput import jax_rollout_fn  # noqa: E402

from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.sim import physics  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

CLOSED_FORM = physics.total_mos_without_each_uav
DEFINITION = physics.total_mos_without_each_uav_by_reassociation
FORMS: dict[str, Callable[..., Any]] = {"definition": DEFINITION, "closed form": CLOSED_FORM}


def env_cases(n: int, batch: int) -> dict[str, Callable[[int], float]]:
    """``label -> run(seed) -> seconds`` of one compiled 100-slot rollout per case (compiled here)."""
    bank = load(default_trace_path("grid10"))
    cases = {}
    for label, credit, form in (("team reward", "team", CLOSED_FORM),
                                ("difference, definition", "difference", DEFINITION),
                                ("difference, closed form", "difference", CLOSED_FORM)):
        env = UAVMecEnv(EnvConfig(num_uavs=n, episode_slots=100, credit=credit), bank)
        params = env.default_params()

        def build(env=env, params=params):
            fn = jax_rollout_fn(env, params, batch, batched=True)
            jax.block_until_ready(fn(jax.random.PRNGKey(0)))  # compile while `form` is bound
            return fn

        fn = traced_with(physics, "total_mos_without_each_uav", form, build)

        def run(seed: int, fn=fn) -> float:
            t0 = time.perf_counter()
            jax.block_until_ready(fn(jax.random.PRNGKey(seed)))
            return time.perf_counter() - t0

        cases[label] = run
    return cases


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--uavs", default="5,10", help="N values (default 5,10)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--batch", type=int, default=256, help="envs of the env-step rows (default 256)")
    ap.add_argument("--no-train", action="store_true", help="env-step rows only")
    ap.add_argument("--out", default="benchmarks/results/difference_rewards_cost.json")
    args = ap.parse_args()
    uavs = [int(x) for x in args.uavs.split(",") if x.strip()]
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    for n in uavs:
        cases = env_cases(n, args.batch)
        secs: dict[str, list[float]] = {k: [] for k in cases}
        for r in range(args.rounds):
            for label, run in cases.items():
                secs[label].append(run(r + 1))
        for label, s in secs.items():
            sps = [args.batch * 100 / x for x in s]
            us = float(np.median(s)) / (args.batch * 100) * 1e6
            rows.append({"part": "env step", "num_uavs": n, "B": args.batch, "case": label, "sps_rounds": sps,
                         "sps_median": float(np.median(sps)), "us_per_env_step": us})
            print(f"env step  N = {n:>2}  {label:<26} {rows[-1]['sps_median']:>10,.0f} env-steps/s "
                  f"({rows[-1]['us_per_env_step']:.2f} us)", flush=True)
    if not args.no_train:
        for n in uavs:
            over = {"scenario": "grid10", "ppo": {"imitation_coef": 0.0}, "env": {"num_uavs": n}}
            sps: dict[str, list[float]] = {k: [] for k in FORMS}
            for r in range(args.rounds):
                for label, form in FORMS.items():
                    cfg = train_config(over)
                    timing = traced_with(physics, "total_mos_without_each_uav", form,
                                         lambda cfg=cfg: tt.time_chunk(cfg, repeats=3))
                    sps[label].append(timing["sps"])
                    print(f"training  N = {n:>2}  round {r}  {label:<12} {sps[label][-1]:>10,.0f} env-steps/s",
                          flush=True)
            for label, s in sps.items():
                rows.append({"part": "training chunk", "num_uavs": n, "case": f"difference, {label}", "overrides": over,
                             "sps_rounds": s, "sps_median": float(np.median(s))})
    finish_ab("difference_rewards_cost", rows, "difference, definition", "x_definition", args.out, args.rounds,
              load_before)


if __name__ == "__main__":
    main()
