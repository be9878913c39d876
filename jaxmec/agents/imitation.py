"""DAgger imitation for the PPO learners: the expert, its labels, the loss and its weight schedule.

The expert (:attr:`~jaxmec.agents.ppo.PPOConfig.expert`) labels the states the learner's *own* rollout
visits (DAgger, Ross et al. 2011); the PPO loss adds ``w(u) * -log pi(a_expert | obs)``, with ``w`` falling
linearly from ``imitation_coef`` to 0 over the first ``imitation_share`` of the updates. Experts:

* ``"greedy"``: the coverage heuristic (:func:`jaxmec.agents.reference.make_greedy_policy`; the current
  frame's true vehicle positions);
* ``"lookahead"``: the movement-limited one-step planner on the true MOS of the slot about to be played
  (:func:`jaxmec.agents.oracle.make_lookahead_policy`), an order of magnitude dearer than the heuristic or
  more, so it may label only every ``k``-th env of the rollout (``imitation_label_every``, resolved by
  :func:`label_stride`; the loss then averages over the labelled states);
* ``"lookahead_current"``: the same planner on the *current* frame (the one the observation shows), so its
  labels depend only on what is known when the move is chosen (``reads_next_frame=False``).

Every function here is for one seed and runs under ``jit`` / the seed ``vmap``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from jaxmec.agents.oracle import make_lookahead_policy
from jaxmec.agents.reference import make_greedy_policy
from jaxmec.errors import ConfigError
from jaxmec.sim.params import EnvParams
from jaxmec.sim.rollout import Policy
from jaxmec.sim.types import EnvState, Observation

Array = jax.Array

#: The experts :func:`make_expert` knows.
EXPERTS: tuple[str, ...] = ("greedy", "lookahead", "lookahead_current")


def make_expert(env_cfg: Any, name: str) -> Policy:
    """The expert ``name`` (one of :data:`EXPERTS`) for env config ``env_cfg``, a :data:`~jaxmec.sim.rollout.Policy`."""
    if name not in EXPERTS:
        raise ConfigError(f"ppo.expert: expected one of {', '.join(EXPERTS)}, got {name!r}")
    if name == "greedy":
        return make_greedy_policy(env_cfg)
    return make_lookahead_policy(env_cfg, reads_next_frame=name == "lookahead")


#: ``imitation_label_every = 0`` ("auto"): the expert labels every ``AUTO_STRIDE_MAX``-th env up to
#: ``AUTO_LABELS_PER_ENV_SLOT / AUTO_STRIDE_MAX`` UAVs, and beyond that a share ``N / AUTO_LABELS_PER_ENV_SLOT``
#: of the envs (every 4th at N = 10). More labels than every 8th env make no difference at N = 5 and help at
#: N = 10, where the fleet's coordination is harder (docs/training.md, "Imitation").
AUTO_STRIDE_MAX: int = 8
AUTO_LABELS_PER_ENV_SLOT: int = 40


def label_stride(every: int, num_agents: int) -> int:
    """The env stride the expert labels at (envs ``0, k, 2k, ...`` of each rollout): ``every`` when it is
    ``>= 1``; for ``0`` ("auto") ``k = clip(round(40 / N), 1, 8)`` for ``N = num_agents`` UAVs, so ``k = 8`` for
    ``N <= 5``, 7, 6, 5, 4, 4 for ``N = 6..10`` and 1 from ``N = 27`` (halves round up)."""
    if every < 0:
        raise ConfigError(f"ppo.imitation_label_every: expected 0 (auto) or a stride >= 1, got {every}")
    if every >= 1:
        return every
    if num_agents < 1:
        raise ConfigError(f"env.num_uavs: expected >= 1 to choose the expert's label stride, got {num_agents}")
    k = (AUTO_LABELS_PER_ENV_SLOT + num_agents // 2) // num_agents
    return max(1, min(AUTO_STRIDE_MAX, k))


def imitation_weight_at(cfg: Any, update: Array, num_updates: int) -> Array:
    """The imitation loss weight at ``update``: ``cfg.imitation_coef`` falling linearly to 0 over
    ``cfg.imitation_share`` of the ``num_updates`` (``cfg`` a :class:`~jaxmec.agents.ppo.PPOConfig`)."""
    horizon = max(cfg.imitation_share * num_updates, 1e-9)
    return cfg.imitation_coef * jnp.clip(1.0 - update.astype(jnp.float32) / horizon, 0.0, 1.0)


def label_states(
    expert: Policy,
    obs: Observation,
    env_state: EnvState,
    env_params: EnvParams,
    key: Array,
    every: int,
    num_agents: int,
) -> Array:
    """The expert's actions ``[B, N]`` int32 for the batch ``obs`` / ``env_state`` (leaves ``[B, ...]``): envs
    ``0, every, 2 every, ...`` labelled, the others ``-1``."""
    if every == 1:
        return jax.vmap(expert, in_axes=(None, 0, 0, None, None))(None, obs, env_state, env_params, key)
    sub_obs, sub_state = jax.tree.map(lambda x: x[::every], (obs, env_state))
    labels = jax.vmap(expert, in_axes=(None, 0, 0, None, None))(None, sub_obs, sub_state, env_params, key)
    batch = env_state.t.shape[0]
    return jnp.full((batch, num_agents), -1, jnp.int32).at[::every].set(labels)


def imitation_loss(expert_log_prob: Array, expert_action: Array, every: int) -> Array:
    """``-mean log pi(a_expert | obs)`` over the labelled states: ``expert_log_prob [...]`` is the policy's
    log-probability of the expert's action (0 where unlabelled, ``expert_action == -1``)."""
    if every == 1:
        return -jnp.mean(expert_log_prob)
    labelled = (expert_action >= 0).astype(jnp.float32)
    return -jnp.sum(expert_log_prob) / jnp.maximum(jnp.sum(labelled), 1.0)
