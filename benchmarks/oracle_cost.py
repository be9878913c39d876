"""What the lookahead planner and the oracle cost: each candidate's association split around the moving UAV
against a pass over every access point's row.

Usage::

    python benchmarks/oracle_cost.py [--uavs 5,10] [--rounds 3] [--batch 16] [--no-train]
        [--out benchmarks/results/oracle_cost.json]

The lookahead planner (:func:`jaxmec.agents.oracle.lookahead_actions`) is the PPO learners' default DAgger expert
(every 8th env of every rollout) and the ``lookahead`` reference row of every evaluation. For UAV ``k`` it
scores ``A`` candidate moves, each a max-SNR association, rates and MOS over the slot's ``M`` vehicles. The
**baseline** here (``every row``, the planner before) wrote each candidate's row into the ``[N, M]`` UAV rows
and ran :func:`jaxmec.sim.physics.serve_rows`' running pass over all ``N + 1`` access points, so XLA built and
read ``[A, N, M]`` tables per UAV. The planner now keeps the best of the access points below UAV ``k`` (the BS and
the moves already chosen) as a running best and those above it from one backward pass
(:func:`jaxmec.sim.association.later_best_access`), and associates each candidate in ``O(M)``
(:func:`jaxmec.sim.association.associate_with_row`). Same moves bit for bit (``tests/test_oracle_and_references.py``
against a whole-slot simulation per candidate; ``tests/test_difference_rewards.py`` against ``serve_rows`` on
adversarial SNR tables).

The **oracle** (:func:`jaxmec.agents.oracle.oracle_cells`) places the UAVs one after another, each on the best of
``P`` lattice points (100 on grid10). Its baseline (``every row``, the oracle before) simulated a whole slot
per candidate: ``N + 1`` rows of links, the association over all of them, rates and MOS, ``N * P`` times per
slot. It now computes the ``P`` candidates' links once per slot and associates each candidate against the running
best of the BS and the UAVs placed before it (the UAVs not yet placed sit on the candidate and never win a
vehicle). Same cells bit for bit (``tests/test_oracle_and_references.py``, against a whole-slot simulation per
candidate).

Every case interleaved over ``--rounds`` rounds in one process (the host drifts by 20-40% between processes, so
only these in-process ratios are claimed); the baseline is swapped in by rebinding ``oracle.lookahead_actions``
while a program is traced:

* **planner**: the planner alone, vmapped over ``--batch`` envs (16: the envs a training chunk labels per host
  device, 64 envs / 8 x 2 seeds) for 100 slots in one jitted scan (the env states held fixed, the frame
  advancing), in us per env-step;
* **oracle episodes**: ``--batch`` envs playing one 100-slot episode with the oracle's placements (what
  ``jaxmec eval``'s ``oracle`` row plays, 32 episodes per replicate), env-steps/s;
* **training**: the runner's jitted, seed-vmapped training chunk as ``jaxmec train`` runs it, defaults (grid10,
  the planner labelling every 8th env), via ``train_throughput.time_chunk``.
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

from jaxmec.agents import oracle  # noqa: E402
from jaxmec.env import EnvConfig, UAVMecEnv  # noqa: E402
from jaxmec.experiment.config import train_config  # noqa: E402
from jaxmec.sim import lattice, physics, rollout  # noqa: E402
from jaxmec.sim.params import map_view  # noqa: E402
from jaxmec.traces import default_trace_path, load  # noqa: E402

SLOTS = 100
SPLIT = oracle.lookahead_actions
SPLIT_ORACLE = oracle.oracle_cells


def every_row(
    cfg: Any, key: jax.Array, uav_cell: jax.Array, seed: jax.Array, frame: jax.Array, params: Any, tie_target: jax.Array
) -> jax.Array:
    """The baseline: the planner before, each candidate row written into the UAV rows and associated by
    ``serve_rows``' running pass over all ``N + 1`` access points."""
    params = map_view(params, seed)
    res = physics.simulate_slot(cfg, key, uav_cell, seed, frame, params)
    deltas = lattice.action_deltas(cfg)
    legal = lattice.action_mask(cfg, uav_cell)
    present_f = res.present.astype(jnp.float32)
    px, py = res.vehicle_xy[:, 0], res.vehicle_xy[:, 1]

    def pick(rows: tuple[jax.Array, jax.Array], k: jax.Array) -> tuple[tuple[jax.Array, jax.Array], jax.Array]:
        snr, ok = rows
        cand = jnp.clip(uav_cell[k][None, :] + deltas, 0, lattice.lattice_max(cfg))
        active = jnp.broadcast_to(res.active[k], (deltas.shape[0],))
        c_snr, c_ok = physics.eligible_uav_snr(
            cfg, lattice.cell_positions_m(cfg, cand, params), active, px, py, res.present, params
        )

        def total_mos(s: jax.Array, o: jax.Array) -> jax.Array:
            mos = physics.serve_rows(
                cfg, res.snr[0], snr.at[k].set(s), res.eligible[0], ok.at[k].set(o), res.bs_gain, params
            )[2]
            return (mos * present_f).sum()

        scores = jax.vmap(total_mos)(c_snr, c_ok)
        best = jnp.max(jnp.where(legal[k], scores, -jnp.inf))
        d2 = ((cand[:, :2] - tie_target[k][None, :]) ** 2).sum(-1).astype(jnp.float32)
        a = lattice.first_max_index(-d2, legal[k] & (scores == best))
        return (snr.at[k].set(c_snr[a]), ok.at[k].set(c_ok[a])), a

    return jax.lax.scan(pick, (res.snr[1:], res.eligible[1:]), jnp.arange(cfg.num_uavs))[1]


def oracle_every_row(
    cfg: Any, key: jax.Array, seed: jax.Array, frame: jax.Array, params: Any, all_altitudes: bool | None = None
) -> jax.Array:
    """The baseline: the oracle before, a whole slot simulated per candidate (the UAVs not yet placed on it)."""
    cand = oracle.candidate_cells(cfg, params, all_altitudes)
    agent = jnp.arange(cfg.num_uavs)

    def place(cells: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
        def score(c: jax.Array) -> jax.Array:
            cc = jnp.where((agent < k)[:, None], cells, c[None, :])
            return physics.simulate_slot(cfg, key, cc, seed, frame, params).metrics["total_mos"]

        scores = jax.vmap(score)(cand)
        best = lattice.first_max_index(scores, jnp.ones(scores.shape, bool))
        return cells.at[k].set(cand[best]), scores[best]

    return jax.lax.scan(place, jnp.zeros((cfg.num_uavs, 3), jnp.int32), jnp.arange(cfg.num_uavs))[0]


FORMS: dict[str, Callable[..., Any]] = {"every row": every_row, "split around UAV k": SPLIT}
ORACLE_FORMS: dict[str, Callable[..., Any]] = {"every row": oracle_every_row, "split around UAV k": SPLIT_ORACLE}


def env_cases(n: int, batch: int) -> dict[tuple[str, str], Callable[[int], float]]:
    """``(part, form) -> run(seed) -> seconds`` of one compiled program per case (compiled here)."""
    env = UAVMecEnv(EnvConfig(num_uavs=n, episode_slots=SLOTS), load(default_trace_path("grid10")))
    params = env.default_params()
    _, states = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(jax.random.PRNGKey(0), batch), params)

    def planner_program() -> Callable[[jax.Array], Any]:
        """A fresh function per form: ``jax.jit`` caches traces by function."""
        policy = oracle.make_lookahead_policy(env.config)

        def planner(key: jax.Array) -> jax.Array:
            def body(t: jax.Array, k: jax.Array) -> tuple[jax.Array, jax.Array]:
                st = states.replace(t=jnp.minimum(states.t + t, SLOTS - 2))
                acts = jax.vmap(policy, in_axes=(None, None, 0, None, 0))(
                    None, None, st, params, jax.random.split(k, batch)
                )
                return t + 1, acts.sum()

            return jax.lax.scan(body, jnp.int32(0), jax.random.split(key, SLOTS))[1]

        return planner

    cases = {}
    for label, form in FORMS.items():
        cases[("planner", label)] = compiled_case(oracle, "lookahead_actions", form, planner_program())
    for label, form in ORACLE_FORMS.items():

        def episodes(k: jax.Array) -> Any:
            return rollout.episode_rollout(
                env, params, k, batch, oracle.oracle_placement(env.config, params), place=True
            )[1]

        cases[("oracle episodes", label)] = compiled_case(oracle, "oracle_cells", form, episodes)
    return cases


def training_rows(n: int, rounds: int) -> list[dict[str, Any]]:
    """The training chunk at ``N = n``, defaults (the planner labelling every 8th env), each form in turn."""
    over = {"scenario": "grid10", "env": {"num_uavs": n}}
    return training_chunk_rows(
        lambda cfg: tt.time_chunk(cfg, repeats=3),
        train_config(over),
        over,
        oracle,
        "lookahead_actions",
        FORMS,
        n,
        rounds,
        "training chunk, defaults",
    )


def main() -> None:
    run_ab(
        "oracle_cost",
        __doc__,
        "benchmarks/results/oracle_cost.json",
        "planner rows",
        env_cases,
        SLOTS,
        training_rows,
        "every row",
        "x_baseline",
        batch=16,
    )


if __name__ == "__main__":
    main()
