"""Reference policies: ``random``, ``static`` and ``greedy`` (each also runnable as an algorithm).

* ``random``: every UAV draws a uniformly random *legal* action each slot.
* ``static``: every UAV always plays action 0 (``stay``) from the env's initial
  deployment (``EnvConfig.deployment``).
* ``greedy``: a coverage heuristic that reads the **true vehicle positions** (the current
  trace frame, through ``env_state`` and ``env_params``; a learner sees only its
  observation), at lattice resolution, plus all UAV cells. Each slot it picks targets one
  after the other: the horizontal lattice cell holding the most present vehicles not yet
  covered (within ``R_cov`` of an already chosen target) becomes the next target and goes
  to the nearest UAV without one (ties: lowest index); when no uncovered vehicle is left,
  the remaining UAVs keep their position. Every UAV then takes the legal action that brings
  it closest to its target (squared lattice distance; ties: the fewest altitude changes,
  then the lowest action index, so ``stay`` wins at the target).

All three are :data:`~jaxmec.sim.rollout.Policy` functions. :func:`build` runs one as an
algorithm that does not learn (one synchronised episode in ``num_envs`` envs per update), so
that ``jaxmec train --algo greedy`` writes the same curves and files as the learners.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxmec.agents.base import MASK_LOGIT, MOVE_RATE, TRAINING_METRICS, Algorithm, chunk_of, synchronised_episode
from jaxmec.errors import ConfigError
from jaxmec.sim import lattice
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams, coverage_radius_sq_m2, map_view
from jaxmec.sim.rollout import Policy, batch_policy
from jaxmec.sim.types import EnvState, Observation
from jaxmec.validation import Validated, setting

Array = jax.Array

POLICIES: tuple[str, ...] = ("random", "static", "greedy")

#: Metrics of one iteration.
METRIC_NAMES: tuple[str, ...] = (*TRAINING_METRICS, MOVE_RATE)


def random_policy(
    policy_params: Any, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array
) -> Array:
    """Uniform over legal moves: ``obs.action_mask [N, A]`` -> actions ``[N]``."""
    logits = jnp.where(obs.action_mask, 0.0, MASK_LOGIT)
    return jax.random.categorical(key, logits).astype(jnp.int32)


def static_policy(
    policy_params: Any, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array
) -> Array:
    """Always action 0 ("stay"): the UAVs keep their initial deployment."""
    return jnp.zeros(obs.action_mask.shape[:-1], jnp.int32)


def within_coverage(positions: Array, centre: Array, r2: Array) -> Array:
    """``[M]`` bool: the vehicles at ``positions [M, 2]`` (m) within ``sqrt(r2)`` of ``centre [2]`` (m).

    ``dx^2 + dy^2 <= r2`` written out, equal bit for bit to ``((positions - centre) ** 2).sum(-1)``, which
    XLA:CPU runs as a slow reduction over a size-2 axis (the larger part of the heuristic's time).
    """
    return (positions[:, 0] - centre[0]) ** 2 + (positions[:, 1] - centre[1]) ** 2 <= r2


def greedy_targets(
    cfg: EnvConfig, uav_cell: Array, positions: Array, present: Array, env_params: EnvParams, alive: Array | None = None
) -> Array:
    """Greedy targets ``[N, 2]`` int32 (horizontal lattice cells) for one env.

    Args:
      uav_cell: ``[N, 3]`` current cells.
      positions: ``[M, 2]`` vehicle positions (m) of the current frame.
      present: ``[M]`` bool.
      env_params: the env params (several maps: the current trace seed's :func:`~jaxmec.sim.params.map_view`).
      alive: ``[N]`` bool, the flying UAVs (`EnvState.alive`; ``None``: all); absent ones take no target.
    """
    gx, gy = cfg.lattice_xy
    n = cfg.num_uavs
    col = lattice.column_of(cfg, positions, env_params)  # [M, 2]
    col_id = col[:, 0] * gy + col[:, 1]  # [M]
    cells = jnp.stack([jnp.arange(gx * gy) // gy, jnp.arange(gx * gy) % gy, jnp.zeros(gx * gy, jnp.int32)], -1)
    centres = lattice.cell_positions_m(cfg, cells, env_params)[:, :2]  # [G, 2]
    r2 = coverage_radius_sq_m2(env_params)

    def pick(carry: tuple, _: None) -> tuple[tuple, None]:
        covered, assigned, target = carry
        # Uncovered vehicles per lattice column [G], by a scatter-add (a one-hot [M, G] reduction per pick cost
        # ~20% of a training update on XLA:CPU); integer counts, so exact in any order.
        counts = jnp.zeros((gx * gy,), jnp.float32).at[col_id].add((present & ~covered).astype(jnp.float32))
        g = lattice.first_max_index(counts, jnp.ones_like(counts, bool))
        tgt = jnp.stack([g // gy, g % gy]).astype(jnp.int32)
        d2 = ((uav_cell[:, :2] - tgt[None, :]) ** 2).sum(-1)
        u = lattice.first_max_index(-d2.astype(jnp.float32), ~assigned)
        some = counts[g] > 0
        if alive is not None:  # every flying UAV has its target: the remaining picks change nothing
            some = some & (~assigned).any()
        target = jnp.where(some, target.at[u].set(tgt), target)
        assigned = assigned.at[u].set(assigned[u] | some)
        near = within_coverage(positions, centres[g], r2)
        covered = covered | (near & some)
        return (covered, assigned, target), None

    taken = jnp.zeros((n,), bool) if alive is None else ~alive  # absent UAVs count as assigned
    init = (jnp.zeros(present.shape, bool), taken, uav_cell[:, :2])
    (_, _, target), _ = jax.lax.scan(pick, init, None, length=n)
    return target


def greedy_actions(cfg: EnvConfig, uav_cell: Array, target: Array, env_params: EnvParams | None = None) -> Array:
    """``[N]`` int32 legal actions moving each UAV closest to its horizontal ``target [N, 2]`` (``env_params``:
    the map's, which ``frame="metric"`` needs for its legal moves)."""
    deltas = lattice.action_deltas(cfg)  # [A, 3]
    nxt = uav_cell[:, None, :] + deltas[None, :, :]  # [N, A, 3] (illegal ones masked below)
    d2 = ((nxt[..., :2] - target[:, None, :]) ** 2).sum(-1).astype(jnp.float32)
    cost = d2 + 1e-3 * jnp.abs(deltas[None, :, 2]).astype(jnp.float32)
    return lattice.first_max_index(-cost, lattice.action_mask(cfg, uav_cell, env_params))


def make_greedy_policy(cfg: EnvConfig) -> Policy:
    """The ``greedy`` heuristic as a :data:`~jaxmec.sim.rollout.Policy` (reads ``env_state`` and ``env_params``)."""

    def greedy(policy_params: Any, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array) -> Array:
        if env_state is None or env_params is None:
            raise ConfigError("the greedy heuristic reads the true vehicle positions: pass env_state and env_params")
        frame = env_state.start_frame + env_state.t
        env_params = map_view(env_params, env_state.trace_seed)
        pos = env_params.trace.positions[env_state.trace_seed, frame]
        present = env_params.trace.present[env_state.trace_seed, frame]
        alive = env_state.alive if cfg.masks_agents else None
        return greedy_actions(
            cfg,
            env_state.uav_cell,
            greedy_targets(cfg, env_state.uav_cell, pos, present, env_params, alive),
            env_params,
        )

    return greedy


def make_policy(cfg: EnvConfig, name: str) -> Policy:
    """The reference policy ``name`` (``random``, ``static`` or ``greedy``) for env config ``cfg``."""
    if name not in POLICIES:
        raise ConfigError(f"policy: expected one of {', '.join(POLICIES)}; got {name!r}")
    return {"random": random_policy, "static": static_policy}.get(name) or make_greedy_policy(cfg)


@dataclasses.dataclass(frozen=True)
class ReferenceConfig(Validated):
    """A reference policy run as an algorithm: ``num_envs`` envs per iteration (``None``: ``ppo.num_envs``)."""

    num_envs: int | None = setting(None, lo=1, hi=1 << 20)


@struct.dataclass
class ReferenceState:
    """A reference policy's (trivial) state: ``rng`` raw ``uint32[2]`` key and ``update`` int32."""

    rng: Array
    update: Array


def build(
    env: UAVMecEnv, env_params: EnvParams, total_steps: int, cfg: ReferenceConfig, name: str
) -> Algorithm[ReferenceState]:
    """Reference policy ``name`` as an :class:`~jaxmec.agents.base.Algorithm` that does not learn."""
    if cfg.num_envs is None:
        raise ConfigError("num_envs: set ReferenceConfig.num_envs (the experiment fills it from ppo.num_envs)")
    policy = make_policy(env.config, name)
    b = cfg.num_envs

    def init(key: Array, env_params: EnvParams) -> ReferenceState:
        return ReferenceState(rng=jnp.asarray(key), update=jnp.zeros((), jnp.int32))

    def iteration(state: ReferenceState, env_params: EnvParams) -> tuple[ReferenceState, dict[str, Array]]:
        rng, k = jax.random.split(state.rng)
        _, metrics = synchronised_episode(env, env_params, k, b, None, batch_policy(policy, None, env_params))
        return dataclasses.replace(state, rng=rng, update=state.update + 1), metrics

    steps = b * env.config.episode_slots
    return Algorithm(
        name=name,
        init=init,
        make_chunk=lambda k: chunk_of(iteration, k),
        policy=policy,
        policy_params=lambda state: None,
        num_updates=max(1, int(total_steps) // steps),
        steps_per_update=steps,
        metric_names=METRIC_NAMES,
        describe={"config": dataclasses.asdict(cfg)},
    )
