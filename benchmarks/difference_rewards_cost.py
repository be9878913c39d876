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

import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput as tt  # noqa: E402  (sets the host devices before JAX starts)

# isort: split
import jax  # noqa: E402
from _common import interleaved_training_rows, run_ab, traced_with  # noqa: E402
from env_throughput import SLOTS, jax_rollout_fn  # noqa: E402

from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.sim import physics  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

CLOSED_FORM = physics.total_mos_without_each_uav
DEFINITION = physics.total_mos_without_each_uav_by_reassociation
FORMS: dict[str, Callable[..., Any]] = {"definition": DEFINITION, "closed form": CLOSED_FORM}


def env_cases(n: int, batch: int) -> dict[tuple[str, str], Callable[[int], float]]:
    """``("env step", label) -> run(seed) -> seconds`` of one compiled 100-slot rollout per case (compiled here)."""
    bank = load(default_trace_path("grid10"))
    cases = {}
    for label, credit, form in (
        ("team reward", "team", CLOSED_FORM),
        ("difference, definition", "difference", DEFINITION),
        ("difference, closed form", "difference", CLOSED_FORM),
    ):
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

        cases[("env step", label)] = run
    return cases


def training_rows(n: int, rounds: int) -> list[dict[str, Any]]:
    """The training chunk at ``N = n``, defaults with imitation off, each form in turn over ``rounds`` rounds."""
    over = {"scenario": "grid10", "ppo": {"imitation_coef": 0.0}, "env": {"num_uavs": n}}
    return [
        {**row, "overrides": over}
        for row in interleaved_training_rows(
            lambda cfg: tt.time_chunk(cfg, repeats=3),
            train_config(over),
            physics,
            "total_mos_without_each_uav",
            FORMS,
            n,
            rounds,
            "training chunk",
            case_prefix="difference, ",
        )
    ]


def main() -> None:
    run_ab(
        "difference_rewards_cost",
        __doc__,
        "benchmarks/results/difference_rewards_cost.json",
        "env-step rows",
        env_cases,
        SLOTS,
        training_rows,
        "difference, definition",
        "x_definition",
    )


if __name__ == "__main__":
    main()
