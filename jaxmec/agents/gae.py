"""Generalised advantage estimation under auto-reset (Schulman et al. 2016), pure and tested against NumPy."""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array


def compute_gae(
    rewards: Array,
    values: Array,
    next_values: Array,
    terminated: Array,
    dones: Array,
    gamma: float,
    lam: float,
) -> tuple[Array, Array]:
    """Generalised advantage estimation with explicit next-state values.

    ``delta_t = r_t + gamma * (1 - terminated_t) * next_values_t - values_t``,
    ``A_t = delta_t + gamma * lam * (1 - done_t) * A_{t+1}``. With auto-reset,
    ``next_values_t`` must be ``V(final_obs_t)`` on truncated slots and
    ``V(obs_{t+1})`` elsewhere (``V(last_obs)`` for the last slot).

    Args:
      rewards: ``[T, ...]``, broadcastable to ``values``.
      values: ``[T, ...]``, ``V(obs_t)``.
      next_values: ``[T, ...]``, the value of the next state (above).
      terminated: ``[T, ...]`` bool, broadcastable to ``values``: no bootstrap from slot ``t``.
      dones: ``[T, ...]`` bool, broadcastable to ``values``: the episode ended at slot ``t`` (terminated or
        truncated), so the advantage does not run on into the next episode.
      gamma: the discount factor.
      lam: GAE's ``lambda``.

    Returns:
      ``(advantages, targets)``, both ``values``-shaped; ``targets = A + V``.
    """
    values = jnp.asarray(values)
    shape = values.shape
    r = jnp.broadcast_to(rewards, shape).astype(values.dtype)
    term = jnp.broadcast_to(terminated, shape).astype(values.dtype)
    done = jnp.broadcast_to(dones, shape).astype(values.dtype)
    deltas = r + gamma * (1.0 - term) * next_values - values

    def body(adv_next: Array, x: tuple[Array, Array]) -> tuple[Array, Array]:
        delta, d = x
        adv = delta + gamma * lam * (1.0 - d) * adv_next
        return adv, adv

    _, adv = jax.lax.scan(body, jnp.zeros(shape[1:], values.dtype), (deltas, done), reverse=True)
    return adv, adv + values


def bootstrap_values(values: Array, last_value: Array, final_values: Array, truncated: Array) -> Array:
    """Next-state values for GAE under auto-reset.

    Args:
      values: ``[T, B, ...]`` ``V(obs_t)`` of the rollout.
      last_value: ``[B, ...]`` ``V`` of the observation after the last slot.
      final_values: ``[T, B, ...]`` ``V(final_obs_t)`` (used where truncated).
      truncated: ``[T, B]`` bool, truncated and not terminated.

    Returns:
      ``[T, B, ...]``: ``V(final_obs_t)`` on truncated slots, else ``V(obs_{t+1})``.
    """
    nxt = jnp.concatenate([values[1:], last_value[None]], axis=0)
    mask = truncated.reshape(truncated.shape + (1,) * (values.ndim - truncated.ndim))
    return jnp.where(mask, final_values, nxt)
