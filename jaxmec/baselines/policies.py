"""Reference policies with the learners' interface: ``random``, ``static`` and ``greedy``.

* ``random``: every UAV draws a uniformly random *legal* action each slot.
* ``static``: every UAV always plays action 0 (``stay``) from the env's initial
  deployment (``EnvConfig.deployment``: ``margin``, ``random`` or ``kmeans``).
* ``greedy``: a coverage heuristic that reads the **env state** (the current trace
  frame's vehicle positions, i.e. what the observation's vehicle channel shows, at
  lattice resolution, plus all UAV cells). Each slot it picks targets one after the
  other: the horizontal lattice cell holding the most present vehicles not yet
  covered (within ``R_cov`` of an already chosen target) becomes the next target and
  goes to the nearest UAV without one (ties: lowest index); when no uncovered vehicle
  is left, the remaining UAVs keep their position. Every UAV then takes the legal
  action that brings it closest to its target (squared lattice distance; ties: the
  fewest altitude changes, then the lowest action index, so ``stay`` wins at the target).

They do not learn: one "iteration" of :func:`make_update_chunk` plays one synchronised
episode in ``num_envs`` envs and reports the shared metrics, so that they run under the
same runner and produce the same curves as the learners.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxmec.baselines import common
from jaxmec.baselines.common import Array
from jaxmec.env_params import ACTION_SETS
from jaxmec.errors import ConfigError

POLICIES: tuple[str, ...] = ("random", "static", "greedy")

#: Metrics of one iteration.
METRIC_NAMES: tuple[str, ...] = common.BASE_METRICS + common.ROLLOUT_EXTRA


@dataclasses.dataclass(frozen=True)
class PolicyConfig:
    """Configuration of a reference policy.

    Attributes:
      policy: ``random``, ``static`` or ``greedy``.
      num_envs: ``B`` envs per iteration (one synchronised episode each).
    """

    policy: str = "random"
    num_envs: int = 256

    def __post_init__(self) -> None:
        common.check_choice("policy", self.policy, POLICIES)
        common.check_int("num_envs", self.num_envs, 1, 1 << 20)


@struct.dataclass
class PolicyState:
    """A reference policy's (trivial) state: ``rng`` raw ``uint32[2]`` key and ``update`` int32."""

    rng: Array
    update: Array


def greedy_targets(env: Any, uav_cell: Array, positions: Array, present: Array, env_params: Any) -> Array:
    """Greedy targets ``[N, 2]`` int32 (horizontal lattice cells) for one env.

    Args:
      uav_cell: ``[N, 3]`` current cells.
      positions: ``[M, 2]`` vehicle positions (m) of the current frame.
      present: ``[M]`` bool.
    """
    gx, gy = env.config.lattice_xy
    n = env.num_agents
    area = env_params.trace.area
    col = jnp.stack([
        jnp.clip(jnp.floor(positions[:, 0] / area[0] * gx), 0, gx - 1),
        jnp.clip(jnp.floor(positions[:, 1] / area[1] * gy), 0, gy - 1),
    ], -1).astype(jnp.int32)  # [M, 2]
    col_id = col[:, 0] * gy + col[:, 1]
    onehot = (col_id[:, None] == jnp.arange(gx * gy)[None, :]).astype(jnp.float32)  # [M, G]
    centres = env._lattice_xyz(
        jnp.stack([jnp.arange(gx * gy) // gy, jnp.arange(gx * gy) % gy, jnp.zeros(gx * gy, jnp.int32)], -1), env_params
    )[:, :2]  # [G, 2]
    r2 = env_params.coverage_radius_m**2

    def pick(carry: tuple, _: None) -> tuple[tuple, None]:
        covered, assigned, target = carry
        counts = ((present & ~covered).astype(jnp.float32)[:, None] * onehot).sum(0)  # [G]
        g = common.first_max_index(counts, jnp.ones_like(counts, bool))
        tgt = jnp.stack([g // gy, g % gy]).astype(jnp.int32)
        d2 = ((uav_cell[:, :2] - tgt[None, :]) ** 2).sum(-1)
        u = common.first_max_index(-d2.astype(jnp.float32), ~assigned)
        some = counts[g] > 0
        target = jnp.where(some, target.at[u].set(tgt), target)
        assigned = assigned.at[u].set(assigned[u] | some)
        near = ((positions - centres[g]) ** 2).sum(-1) <= r2
        covered = covered | (near & some)
        return (covered, assigned, target), None

    init = (jnp.zeros(present.shape, bool), jnp.zeros((n,), bool), uav_cell[:, :2])
    (_, _, target), _ = jax.lax.scan(pick, init, None, length=n)
    return target


def greedy_actions(env: Any, uav_cell: Array, target: Array) -> Array:
    """``[N]`` int32 legal actions moving each UAV closest to its horizontal ``target [N, 2]``."""
    deltas = jnp.asarray(ACTION_SETS[env.config.action_set])  # [A, 3]
    nxt = uav_cell[:, None, :] + deltas[None, :, :]  # [N, A, 3] (illegal ones masked below)
    d2 = ((nxt[..., :2] - target[:, None, :]) ** 2).sum(-1).astype(jnp.float32)
    cost = d2 + 1e-3 * jnp.abs(deltas[None, :, 2]).astype(jnp.float32)
    return common.first_max_index(-cost, env.action_mask(uav_cell))


def _greedy_one(env: Any, env_state: Any, env_params: Any) -> Array:
    frame = env_state.start_frame + env_state.t
    pos = env_params.trace.positions[env_state.trace_seed, frame]
    present = env_params.trace.present[env_state.trace_seed, frame]
    tgt = greedy_targets(env, env_state.uav_cell, pos, present, env_params)
    return greedy_actions(env, env_state.uav_cell, tgt)


def make_init(env: Any, cfg: PolicyConfig) -> Callable[[Array, Any], PolicyState]:
    """``init(key, env_params) -> PolicyState``."""

    def init(key: Array, env_params: Any) -> PolicyState:
        return PolicyState(rng=jnp.asarray(key), update=jnp.zeros((), jnp.int32))

    return init


def _batch_policy(env: Any, cfg: PolicyConfig, env_params: Any) -> common.Policy:
    n = env.num_agents

    def policy(_: Any, es: Any, key: Array) -> Array:
        b = es.uav_cell.shape[0]
        if cfg.policy == "static":
            return jnp.zeros((b, n), jnp.int32)
        if cfg.policy == "random":
            return common.random_legal(key, jax.vmap(env.action_mask)(es.uav_cell))
        return jax.vmap(lambda s: _greedy_one(env, s, env_params))(es)

    return policy


def make_update_chunk(
    env: Any, cfg: PolicyConfig, chunk: int
) -> Callable[[PolicyState, Any], tuple[PolicyState, dict[str, Array]]]:
    """``chunk`` iterations, an episode in ``num_envs`` envs each (no learning): ``(state, env_params) -> (state, m)``.

    Metrics: dict of ``[chunk]`` float32 arrays, :data:`METRIC_NAMES`.
    """
    common.check_int("chunk", chunk, 1)

    def it(state: PolicyState, env_params: Any) -> tuple[PolicyState, dict[str, Array]]:
        rng, k = jax.random.split(state.rng)
        _, metrics = common.episode_rollout(env, env_params, cfg.num_envs, k, None,
                                            _batch_policy(env, cfg, env_params))
        return state.replace(rng=rng, update=state.update + 1), metrics

    def run(state: PolicyState, env_params: Any) -> tuple[PolicyState, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: it(s, env_params), state, None, length=chunk)

    return run


def make_act(env: Any, cfg: PolicyConfig, env_params: Any = None) -> Callable[..., Array]:
    """``act(state, obs, env_state, key, deterministic) -> actions [N]`` for one env.

    ``random`` and ``static`` need only ``obs.action_mask``; ``greedy`` needs ``env_state`` and
    the ``env_params`` given here (its trace holds the vehicle positions). ``random`` stays
    random even when ``deterministic`` (it *is* the policy).
    """
    if cfg.policy == "greedy" and env_params is None:
        raise ConfigError("env_params: the greedy policy reads vehicle positions from the trace; pass env_params")
    n = env.num_agents

    def act(state: Any, obs: Any, env_state: Any, key: Array, deterministic: bool = True) -> Array:
        if cfg.policy == "static":
            return jnp.zeros((n,), jnp.int32)
        if cfg.policy == "random":
            return common.random_legal(key, obs.action_mask)
        if env_state is None:
            raise ConfigError("env_state: the greedy policy needs the env state")
        return _greedy_one(env, env_state, env_params)

    return act
