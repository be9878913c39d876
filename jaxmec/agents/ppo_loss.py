"""PPO's loss, term by term: pure functions of arrays, each testable against hand values.

For one minibatch of agent samples with advantage ``A``, the rollout's log-probability ``log pi_old(a)``
and value ``V_old``, the value target ``R`` and the current policy's ``log pi(a)`` and value ``V``
(Schulman et al. 2017, *Proximal Policy Optimization Algorithms*, eq. 7 and 9)::

    r      = exp(log pi(a) - log pi_old(a))
    L_pg   = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A))                     clipped_surrogate
    L_v    = 0.5 mean((V - R)^2)   or, clipped (PPO2):                        value_loss
             0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))
    H      = mean(-sum_a pi(a) log pi(a))                                     entropy
    KL     ~ mean((r - 1) - log r)                                            approx_kl
    L      = L_pg + c_v L_v - c_H H (+ w_imitation L_imitation)               ppo_loss

``mean`` is the minibatch mean, or the mean over the present agents (:func:`agent_mean_fn`) when the env
pads or fails UAVs. :func:`ppo_loss` evaluates the network on a minibatch and adds the terms up.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple, Protocol

import jax
import jax.numpy as jnp

from jaxmec.agents.imitation import imitation_loss
from jaxmec.agents.network import ActorCritic
from jaxmec.errors import ConfigError
from jaxmec.sim.types import Observation

Array = jax.Array
Mean = Callable[[Array], Array]


class LossConfig(Protocol):
    """The hyper-parameters :func:`ppo_loss` reads (a `jaxmec.agents.ppo.PPOConfig` has them all)."""

    @property
    def norm_adv(self) -> bool: ...
    @property
    def clip_eps(self) -> float: ...
    @property
    def clip_value(self) -> bool: ...
    @property
    def vf_coef(self) -> float: ...
    @property
    def ent_coef(self) -> float: ...
    @property
    def imitation_coef(self) -> float: ...


class Minibatch(NamedTuple):
    """One minibatch of the rollout: leaves ``[T, b, ...]`` (``b`` whole envs) with ``N`` agents each."""

    obs: Observation
    """The `Observation` the actions were picked from."""
    action: Array
    """``[T, b, N]`` the rollout's actions."""
    log_prob: Array
    """``[T, b, N]`` their log-probability under the rollout's policy."""
    value: Array
    """``[T, b, N]`` the rollout critic's values."""
    advantage: Array
    """``[T, b, N]`` GAE advantages."""
    target: Array
    """``[T, b, N]`` value targets (advantage + value)."""
    expert_action: Array | None
    """``[T, b, N]`` the expert's actions (``-1``: unlabelled), or None without imitation."""


def action_log_prob(logp: Array, action: Array) -> Array:
    """``logp[..., action]`` as a one-hot dot (no gather; ``logp [..., A]``, ``action [...]``)."""
    return jnp.sum(jnp.where(jax.nn.one_hot(action, logp.shape[-1], dtype=bool), logp, 0.0), axis=-1)


def entropy(logits: Array) -> Array:
    """Entropy ``-sum_a pi(a) log pi(a)`` of the categorical distributions ``logits [..., A]`` (nats)."""
    logp = jax.nn.log_softmax(logits, axis=-1)
    return -jnp.sum(jnp.exp(logp) * logp, axis=-1)


def agent_mean_fn(present: Array) -> Mean:
    """The mean over the present agents: ``x -> sum(x * w) / max(sum(w), 1)`` with ``w = present`` (a bool
    array of ``x``'s shape), for losses over padded or failed agents (`EnvConfig.masks_agents`)."""
    w = present.astype(jnp.float32)
    total = jnp.maximum(jnp.sum(w), 1.0)
    return lambda x: jnp.sum(x * w) / total


def normalise_advantages(a: Array, mean: Mean = jnp.mean) -> Array:
    """``(a - mu) / (sigma + 1e-8)`` with ``mu`` and ``sigma`` taken by ``mean`` (`jnp.mean`, the minibatch
    statistics; or `agent_mean_fn`'s mean over the present agents)."""
    if mean is jnp.mean:
        return (a - a.mean()) / (a.std() + 1e-8)
    mu = mean(a)
    return (a - mu) / (jnp.sqrt(mean((a - mu) ** 2)) + 1e-8)


def clipped_surrogate(ratio: Array, advantage: Array, clip_eps: float, mean: Mean = jnp.mean) -> Array:
    """PPO's policy loss ``-mean(min(r A, clip(r, 1 - eps, 1 + eps) A))`` (Schulman et al. 2017, eq. 7).

    A sample whose ratio has left ``[1 - eps, 1 + eps]`` in the direction its advantage favours contributes
    the clipped, constant term: no gradient pushes it further.
    """
    clipped = jnp.clip(ratio, 1 - clip_eps, 1 + clip_eps)
    return -mean(jnp.minimum(ratio * advantage, clipped * advantage))


def value_loss(
    value: Array, old_value: Array, target: Array, clip_eps: float, clip_value: bool, mean: Mean = jnp.mean
) -> Array:
    """The critic's loss ``0.5 mean((V - R)^2)``; with ``clip_value`` the PPO2 form
    ``0.5 mean(max((V - R)^2, (V_old + clip(V - V_old, -eps, eps) - R)^2))`` (the larger of the two errors)."""
    if not clip_value:
        return 0.5 * mean((value - target) ** 2)
    v_clip = old_value + jnp.clip(value - old_value, -clip_eps, clip_eps)
    return 0.5 * mean(jnp.maximum((value - target) ** 2, (v_clip - target) ** 2))


def approx_kl(log_ratio: Array, mean: Mean = jnp.mean) -> Array:
    """The KL estimate ``mean((r - 1) - log r)`` of ``KL(pi_old || pi)`` (``r = exp(log_ratio)``; unbiased,
    never negative)."""
    return mean((jnp.exp(log_ratio) - 1.0) - log_ratio)


def ppo_loss(
    net: ActorCritic,
    cfg: LossConfig,
    params: Any,
    mb: Minibatch,
    imitation_weight: Array | float = 0.0,
    label_every: int = 1,
    masked: bool = False,
) -> tuple[Array, tuple[Array, ...]]:
    """``(L, (L_pg, L_v, H, KL[, L_imitation]))`` of one minibatch (module docstring).

    ``masked``: the env pads or fails UAVs; an absent UAV (an all-False action-mask row) leaves every term and
    carries no imitation label. The imitation term (``cfg.imitation_coef > 0``) is `imitation_loss` of the
    expert's labels, weighted by ``imitation_weight``; ``label_every`` is the env stride the expert labelled at.
    """
    logits, v = net.apply_obs(params, mb.obs, mb.action)  # sequential decoding: given the rollout's moves j < i
    logp_all = jax.nn.log_softmax(logits, axis=-1)
    logp = action_log_prob(logp_all, mb.action)
    mean: Mean = jnp.mean
    expert_action = mb.expert_action
    if masked:
        present = mb.obs.action_mask.any(-1)
        mean = agent_mean_fn(jnp.broadcast_to(present, logp.shape))
        if expert_action is not None:
            expert_action, label_every = jnp.where(present, expert_action, -1), 0
    a = normalise_advantages(mb.advantage, mean) if cfg.norm_adv else mb.advantage
    log_ratio = logp - mb.log_prob
    pg = clipped_surrogate(jnp.exp(log_ratio), a, cfg.clip_eps, mean)
    vl = value_loss(v, mb.value, mb.target, cfg.clip_eps, cfg.clip_value, mean)
    ent = mean(entropy(logits))
    kl = approx_kl(log_ratio, mean)
    total = pg + cfg.vf_coef * vl - cfg.ent_coef * ent
    if cfg.imitation_coef <= 0:
        return total, (pg, vl, ent, kl)
    if expert_action is None:
        raise ConfigError("ppo_loss: imitation_coef > 0 needs the minibatch's expert_action labels (got None)")
    # Unlabelled states (-1) match no action: their log-probability term is 0.
    il = imitation_loss(action_log_prob(logp_all, expert_action), expert_action, label_every)
    return total + imitation_weight * il, (pg, vl, ent, kl, il)
