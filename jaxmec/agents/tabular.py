"""Pieces shared by the tabular learners (Q-learning, opponent-modelling Q-learning, the deployment
search): epsilon-greedy selection, the epsilon schedule and the batched TD update.

Every tabular learner trains in *synchronised episodes* (:func:`jaxmec.agents.base.synchronised_episode`):
one iteration resets ``B`` envs and plays one whole episode of ``T`` slots in each; the B envs'
TD errors are combined per table entry by :func:`batched_td_step`.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxmec.errors import ConfigError
from jaxmec.sim.lattice import first_max_index

Array = jax.Array

#: How the B envs' TD errors are combined per table entry (see :func:`batched_td_step`).
BATCH_RULES: tuple[str, ...] = ("mean", "visits")


def require_area_frame(frame: str, learner: str) -> None:
    """ConfigError unless ``frame`` (``EnvConfig.frame``) is ``area``: a table holds one row per lattice cell
    of one map, so the tabular learners keep to the area frame (the metric frame's lattice varies by map)."""
    if frame != "area":
        raise ConfigError(
            f"env.frame: {learner} keeps a table per lattice cell of one map and needs frame='area', got {frame!r}"
        )


def epsilon_greedy(
    key: Array, values: Array, mask: Array, epsilon: Array | float, deterministic: bool = False
) -> Array:
    """Epsilon-greedy exploration over legal actions: a uniform legal action with probability ``epsilon``, else
    an action of the highest value.

    Args:
      key: PRNG key.
      values: ``[..., A]`` action values.
      mask: ``[..., A]`` bool legal actions.
      epsilon: exploration probability (uniform over legal actions).
      deterministic: the argmax, ties to the lowest action index (``stay`` first), no exploration.

    Returns:
      ``[...]`` int32 actions. In training (``deterministic=False``) ties for the highest value are broken
      uniformly at random, so that an all-zero fresh table explores instead of staying.
    """
    if deterministic:
        return first_max_index(values, mask)
    # One uniform draw serves the tie-break and the random action (only one of them is used per
    # agent, chosen by an independent coin), halving the random bits: RNG is a large share of a slot.
    k_u, k_eps = jax.random.split(key)
    u = jax.random.uniform(k_u, values.shape)
    vm = jnp.where(mask, values, -jnp.inf)
    is_best = mask & (vm == vm.max(-1, keepdims=True))
    best = first_max_index(u, is_best)
    rand = first_max_index(u, mask)
    explore = jax.random.uniform(k_eps, values.shape[:-1]) < epsilon
    return jnp.where(explore, rand, best)


def linear_epsilon(it: Array, eps0: float, eps1: float, decay_iters: int) -> Array:
    """Epsilon at iteration ``it``: linear from ``eps0`` to ``eps1`` over ``decay_iters`` (constant if 0)."""
    if decay_iters <= 0:
        return jnp.asarray(eps0, jnp.float32)
    frac = jnp.clip(it.astype(jnp.float32) / decay_iters, 0.0, 1.0)
    return jnp.asarray(eps0 + (eps1 - eps0) * frac, jnp.float32)


def batched_td_step(table: Array, idx: Array, td: Array, lr: float, rule: str, scale: float = 1.0) -> Array:
    """Combine the TD errors of a batch into one tabular update.

    Each entry ``e`` of the flattened ``table`` visited ``n_e > 0`` times in the
    batch (indices ``idx``) moves by ``step(n_e) * scale * mean(td over those visits)``:

    * ``rule="mean"``: ``step = lr``. One averaged update per visited entry and
      slot: a step of ``lr`` on the batch estimate of the *expected* TD error,
      so ``lr`` keeps its per-visit meaning (the paper's sequential update) and
      does not depend on ``B`` or on how many envs happened to visit the entry.
    * ``rule="visits"``: ``step = 1 - (1 - lr)^n_e``, what ``n_e`` sequential
      ``lr`` steps towards one fixed target would give (faster when many envs
      visit an entry; never overshoots since the step stays below 1).

    Args:
      table: any-shaped float32 table.
      idx: ``[K]`` int32 flat indices into ``table``.
      td: ``[K]`` float32 TD errors.
      lr: learning rate.
      rule: ``mean`` or ``visits``.
      scale: extra factor on the step (the pairwise factorisation uses ``1 / (N - 1)``).

    Returns:
      the updated table (same shape).
    """
    flat = table.reshape(-1)
    size = flat.shape[0]
    s = jax.ops.segment_sum(td, idx, num_segments=size)
    n = jax.ops.segment_sum(jnp.ones_like(td), idx, num_segments=size)
    mean = s / jnp.maximum(n, 1.0)
    if rule == "mean":
        step = jnp.where(n > 0, lr, 0.0)
    else:
        step = 1.0 - jnp.exp(n * math.log1p(-lr)) if lr < 1.0 else (n > 0).astype(jnp.float32)
    return (flat + step * scale * mean).reshape(table.shape)


def iterations_for(total_episodes: int, num_envs: int) -> int:
    """Iterations (one synchronised episode in each of ``B`` envs) for ``total_episodes`` of experience."""
    return max(1, -(-int(total_episodes) // int(num_envs)))


class EpsilonSchedule:
    """Mixin of the tabular learners' configs: the epsilon schedule and the discount check.

    Expects the fields ``gamma``, ``epsilon``, ``epsilon_final`` (or ``None``) and
    ``epsilon_decay_iters``.
    """

    def check_discount(self) -> None:
        """``gamma`` must be a discount in [0, 1)."""
        if self.gamma >= 1.0:  # type: ignore[attr-defined]
            raise ConfigError(f"gamma: expected a discount in [0, 1), got {self.gamma}")  # type: ignore[attr-defined]

    def epsilon_at(self, it: Array) -> Array:
        """Epsilon at iteration ``it``: linear from ``epsilon`` to ``epsilon_final``."""
        eps0 = self.epsilon  # type: ignore[attr-defined]
        eps1 = eps0 if self.epsilon_final is None else self.epsilon_final  # type: ignore[attr-defined]
        return linear_epsilon(it, eps0, eps1, self.epsilon_decay_iters)  # type: ignore[attr-defined]
