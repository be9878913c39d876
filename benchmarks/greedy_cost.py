"""What the greedy heuristic costs: its coverage test written out (dx^2 + dy^2) against a sum over the trailing pair.

Usage::

    python benchmarks/greedy_cost.py [--uavs 5,10] [--rounds 3] [--batch 256] [--no-train]
        [--out benchmarks/results/greedy_cost.json]

The greedy heuristic (:mod:`jaxmec.agents.reference`) is a reference row of every evaluation, the ``greedy``
algorithm, and the DAgger expert that labels the learner's states during the first 30% of a default PPO run.
Each of its ``N`` picks tests every vehicle against the chosen cell's coverage disc. Written as
``((positions - centre) ** 2).sum(-1) <= r2`` (the **baseline** here, ``sum_over_pair``), XLA:CPU runs the
``.sum(-1)`` as a reduction over a size-2 axis at ~5 ns per element; the heuristic now uses
:func:`jaxmec.agents.reference.within_coverage`, ``dx^2 + dy^2`` written out: the same bits
(``tests/test_oracle_and_references.py`` checks the targets against a NumPy reference), fewer cycles.

Two measurements, every case interleaved over ``--rounds`` rounds in one process (the host drifts by 20-40%
between processes, so only these in-process ratios are claimed); the baseline is swapped in by rebinding
``reference.within_coverage`` while a program is traced:

* **heuristic**: the heuristic alone, vmapped over ``--batch`` envs for 100 slots in one jitted scan (the
  env's states held fixed, its frame advancing), in us per env-step;
* **greedy episodes**: ``--batch`` envs playing one 100-slot episode with the greedy heuristic's moves (what
  ``jaxmec eval``'s ``greedy`` row and ``jaxmec train --algo greedy`` run), env-steps/s;
* **training**: the runner's jitted, seed-vmapped training chunk as ``jaxmec train`` runs it, defaults (grid10,
  difference rewards, the imitation term on: the first 30% of a run's updates), via
  ``train_throughput.time_chunk``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_throughput as tt  # noqa: E402  (sets the host devices before JAX starts)

# isort: split
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
from _common import compiled_case, run_ab, training_chunk_rows  # noqa: E402

from jaxmec.agents import reference  # noqa: E402
from jaxmec.agents.base import synchronised_episode  # noqa: E402
from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.sim.rollout import batch_policy  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

SLOTS = 100
WRITTEN_OUT = reference.within_coverage


def sum_over_pair(positions: jax.Array, centre: jax.Array, r2: jax.Array) -> jax.Array:
    """The baseline: the squared distance as a sum over the trailing (x, y) axis (the heuristic before)."""
    return ((positions - centre) ** 2).sum(-1) <= r2


FORMS: dict[str, Callable[..., Any]] = {"sum over the pair": sum_over_pair, "written out": WRITTEN_OUT}


def env_cases(n: int, batch: int) -> dict[tuple[str, str], Callable[[int], float]]:
    """``(part, form) -> run(seed) -> seconds`` of one compiled program per case (compiled here)."""
    env = UAVMecEnv(EnvConfig(num_uavs=n, episode_slots=SLOTS), load(default_trace_path("grid10")))
    params = env.default_params()
    greedy = reference.make_greedy_policy(env.config)
    _, states = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), batch), params)

    def programs() -> dict[str, Callable[[jax.Array], Any]]:
        """Fresh functions per form: ``jax.jit`` caches traces by function, so each form needs its own."""

        def heuristic(key: jax.Array) -> jax.Array:
            def body(t: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
                st = states.replace(t=jnp.minimum(states.t + t, SLOTS - 1))
                acts = jax.vmap(greedy, in_axes=(None, None, 0, None, 0))(
                    None, None, st, params, jax.random.split(k, batch)
                )
                return t + 1, acts.sum()

            return jax.lax.scan(body, jnp.int32(0), jax.random.split(key, SLOTS))[1]

        def episodes(key: jax.Array) -> Any:
            return synchronised_episode(env, params, key, batch, None, batch_policy(greedy, None, params))[1]

        return {"heuristic": heuristic, "greedy episodes": episodes}

    cases = {}
    for label, form in FORMS.items():
        for part, fn in programs().items():
            cases[(part, label)] = compiled_case(reference, "within_coverage", form, fn)
    return cases


def training_rows(n: int, rounds: int) -> list[dict[str, Any]]:
    """The training chunk at ``N = n``, defaults (imitation on), each form in turn over ``rounds`` rounds."""
    over = {"scenario": "grid10", "env": {"num_uavs": n}}
    return training_chunk_rows(
        lambda cfg: tt.time_chunk(cfg, repeats=3),
        train_config(over),
        over,
        reference,
        "within_coverage",
        FORMS,
        n,
        rounds,
        "training chunk, imitation on",
    )


def main() -> None:
    run_ab(
        "greedy_cost",
        __doc__,
        "benchmarks/results/greedy_cost.json",
        "heuristic and episode rows",
        env_cases,
        SLOTS,
        training_rows,
        "sum over the pair",
        "x_baseline",
    )


if __name__ == "__main__":
    main()
