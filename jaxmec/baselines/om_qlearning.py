"""Opponent-modelling Q-learning (a Claus & Boutilier joint-action learner), pairwise-factorised.

Each agent ``i`` (state ``s_i``: its own lattice cell, as in :mod:`jaxmec.baselines.qlearning`)
keeps, per own state, the empirical frequencies of every other agent's actions and picks the
action with the largest *expected* joint-action value under them. A joint table
``Q_i(s_i, a_1..a_N)`` has ``A^N`` columns (59,049 for N = 5, A = 9), so it is factorised
over pairs. With ``K = N - 1`` opponents ``j`` (their index order skips ``i``)::

    Q_i(s_i, a_i, a_-i)  ~=  sum_{j != i} Q_ij(s_i, a_i, a_j)                      (additive pairwise model)
    f_ij(s_i, a_j)       =   C_ij(s_i, a_j) / sum_b C_ij(s_i, b)                     (C: visit counts + prior)
    EV_i(s_i, a_i)       =   sum_{j != i} sum_{a_j} f_ij(s_i, a_j) Q_ij(s_i, a_i, a_j)
    a_i                  =   epsilon-greedy over legal a_i of EV_i(s_i, .)

Because opponents are modelled as independent, ``EV_i`` is exactly the expectation of the
additive model under the product of the ``f_ij``. Update after a slot with joint action ``a``::

    delta   = r + gamma * max_{a' legal at s_i'} EV_i(s_i', a') - sum_{j != i} Q_ij(s_i, a_i, a_j)
    Q_ij(s_i, a_i, a_j) <- Q_ij(s_i, a_i, a_j) + (lr / K) * mean_b(delta)   for every j != i
    C_ij(s_i, a_j)      <- C_ij(s_i, a_j) + (number of envs where i was in s_i and j played a_j)

The ``1 / K`` keeps ``lr``'s meaning: the modelled joint value ``sum_j Q_ij`` moves by
``lr * delta`` per visit, as in tabular Q-learning. The B envs' TD errors are averaged per
``(i, j, s_i, a_i, a_j)`` (``batch_rule``, as in qlearning); counts are summed. With N = 1
there is no opponent: one virtual opponent always plays ``stay`` and the method is plain
Q-learning. Tables: ``Q [N, K, S, A, A]`` and ``C [N, K, S, A]`` (``K = max(N - 1, 1)``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec.baselines import common
from jaxmec.baselines.common import Array

#: Metrics of one iteration (the shared ones first).
METRIC_NAMES: tuple[str, ...] = common.BASE_METRICS + common.ROLLOUT_EXTRA + ("td_error", "epsilon", "model_entropy")


@dataclasses.dataclass(frozen=True)
class OMQLearningConfig(common.EpsilonGreedySchedule):
    """Opponent-modelling Q-learning hyper-parameters (static, hashable, validated).

    Attributes: as :class:`~jaxmec.baselines.qlearning.QLearningConfig` (``num_envs``, ``lr``,
    ``gamma``, ``epsilon``, ``epsilon_final``, ``epsilon_decay_iters``, ``batch_rule``, ``q_init``,
    ``total_episodes``) plus ``freq_prior``: the initial count of every opponent action
    (Laplace prior; > 0, so frequencies start uniform and are always defined).
    """

    num_envs: int = 1024
    lr: float = 0.01
    gamma: float = 0.9
    epsilon: float = 0.1
    epsilon_final: float | None = None
    epsilon_decay_iters: int = 0
    batch_rule: str = "mean"
    q_init: float = 0.0
    freq_prior: float = 1.0
    total_episodes: int = 5000

    def __post_init__(self) -> None:
        self.check_tabular_fields()
        common.check_choice("batch_rule", self.batch_rule, common.BATCH_RULES)
        common.check_float("q_init", self.q_init)
        common.check_float("freq_prior", self.freq_prior, 0.0, lo_open=True)
        common.check_int("total_episodes", self.total_episodes, 1)



@struct.dataclass
class OMQLearningState:
    """One seed's opponent-modelling Q-learning state.

    Attributes:
      q: ``[N, K, S, A, A]`` float32 pairwise tables ``Q_ij(s_i, a_i, a_j)`` (``K = max(N - 1, 1)``).
      counts: ``[N, K, S, A]`` float32 opponent-action counts ``C_ij(s_i, a_j)`` (prior included).
      area, altitudes, rng, update: as :class:`~jaxmec.baselines.qlearning.QLearningState`.
    """

    q: Array
    counts: Array
    area: Array
    altitudes: Array
    rng: Array
    update: Array


def opponents(n: int) -> np.ndarray:
    """``[N, K]`` int32: the k-th opponent of agent i (all agents but i, in order; ``[[0]]`` for N = 1)."""
    if n == 1:
        return np.zeros((1, 1), np.int32)
    return np.array([[j for j in range(n) if j != i] for i in range(n)], np.int32)


def frequencies(counts: Array) -> Array:
    """Opponent-action frequencies ``f_ij(s_i, .)``: ``counts`` normalised over the last axis."""
    return counts / counts.sum(-1, keepdims=True)


def expected_values(state_q: Array, counts: Array) -> Array:
    """``EV [N, S, A]``: ``EV_i(s, a) = sum_k sum_b f_ik(s, b) Q_ik(s, a, b)``."""
    return jnp.einsum("nksab,nksb->nsa", state_q, frequencies(counts))


def make_init(env: Any, cfg: OMQLearningConfig) -> Callable[[Array, Any], OMQLearningState]:
    """``init(key, env_params) -> OMQLearningState`` for one seed."""
    n, a = env.num_agents, env.num_actions
    k = max(n - 1, 1)
    s = common.num_states(env)

    def init(key: Array, env_params: Any) -> OMQLearningState:
        return OMQLearningState(
            q=jnp.full((n, k, s, a, a), cfg.q_init, jnp.float32),
            counts=jnp.full((n, k, s, a), cfg.freq_prior, jnp.float32),
            area=jnp.asarray(env_params.trace.area, jnp.float32),
            altitudes=jnp.asarray(env_params.altitudes_m, jnp.float32),
            rng=jnp.asarray(key),
            update=jnp.zeros((), jnp.int32),
        )

    return init


def _opponent_actions(actions: Array, opp: Array, n: int) -> Array:
    """``[..., N, K]`` actions of each agent's opponents (zeros, i.e. stay, for N = 1)."""
    if n == 1:
        return jnp.zeros(actions.shape + (1,), jnp.int32)
    return actions[..., opp]


def make_update_iteration(env: Any, cfg: OMQLearningConfig) -> Callable[[OMQLearningState, Any], tuple]:
    """One iteration ``(state, env_params) -> (state, metrics scalars)``: an episode in B envs, learning every slot."""
    lattice = common.lattice_of(env)
    n, a_dim = env.num_agents, env.num_actions
    k_dim = max(n - 1, 1)
    s_dim = common.num_states(env)
    opp = jnp.asarray(opponents(n))
    agent = jnp.arange(n, dtype=jnp.int32)
    b = cfg.num_envs

    def iteration(state: OMQLearningState, env_params: Any) -> tuple[OMQLearningState, dict[str, Array]]:
        rng, k_ep = jax.random.split(state.rng)
        eps = cfg.epsilon_at(state.update)

        def policy(carry: tuple, es: Any, key: Array) -> Array:
            q, counts = carry
            ev = expected_values(q, counts)  # [N, S, A]
            s = common.cell_to_state(es.uav_cell, lattice)  # [B, N]
            mask = jax.vmap(env.action_mask)(es.uav_cell)
            return common.epsilon_greedy(key, ev[agent, s], mask, eps)

        def learn(carry: tuple, es: Any, actions: Array, reward: Array, es2: Any, info: dict) -> tuple:
            q, counts = carry
            s = common.cell_to_state(es.uav_cell, lattice)  # [B, N]
            s2 = common.cell_to_state(es2.uav_cell, lattice)
            mask2 = jax.vmap(env.action_mask)(es2.uav_cell)
            ev = expected_values(q, counts)
            v2 = jnp.where(mask2, ev[agent, s2], -jnp.inf).max(-1)  # [B, N]
            a_opp = _opponent_actions(actions, opp, n)  # [B, N, K]
            kk = jnp.arange(k_dim, dtype=jnp.int32)
            # Flat indices of (i, k, s_i, a_i, a_opp) and of (i, k, s_i, a_opp).
            base = (agent[None, :, None] * k_dim + kk[None, None, :]) * s_dim + s[..., None]  # [B, N, K]
            q_idx = (base * a_dim + actions[..., None]) * a_dim + a_opp
            pred = q.reshape(-1)[q_idx].sum(-1)  # [B, N]
            td = reward[:, None] + cfg.gamma * v2 - pred  # [B, N]
            td_k = jnp.broadcast_to(td[..., None], q_idx.shape)
            q = common.batched_td_step(q, q_idx.reshape(-1), td_k.reshape(-1), cfg.lr, cfg.batch_rule,
                                       scale=1.0 / k_dim)
            c_idx = (base * a_dim + a_opp).reshape(-1)
            counts = (counts.reshape(-1) + jax.ops.segment_sum(jnp.ones(c_idx.shape, jnp.float32), c_idx,
                                                                num_segments=counts.size)).reshape(counts.shape)
            return (q, counts), {"td_error": jnp.mean(jnp.abs(td))}

        (q, counts), metrics = common.episode_rollout(env, env_params, b, k_ep, (state.q, state.counts), policy,
                                                      learn)
        f = frequencies(counts)
        metrics["epsilon"] = eps
        metrics["model_entropy"] = jnp.mean(-(f * jnp.log(f)).sum(-1))
        return state.replace(q=q, counts=counts, rng=rng, update=state.update + 1), metrics

    return iteration


def make_update_chunk(
    env: Any, cfg: OMQLearningConfig, chunk: int
) -> Callable[[OMQLearningState, Any], tuple[OMQLearningState, dict[str, Array]]]:
    """``chunk`` iterations in one ``lax.scan``: ``(state, env_params) -> (state, metrics [chunk])``."""
    common.check_int("chunk", chunk, 1)
    it = make_update_iteration(env, cfg)

    def run(state: OMQLearningState, env_params: Any) -> tuple[OMQLearningState, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: it(s, env_params), state, None, length=chunk)

    return run


def make_act(env: Any, cfg: OMQLearningConfig, env_params: Any = None) -> Callable[..., Array]:
    """``act(state, obs, env_state, key, deterministic) -> actions [N]``: (epsilon-)greedy on ``EV_i``.

    Cells from ``env_state.uav_cell``, or decoded from ``obs.uav_positions_m`` when ``env_state`` is None.
    """
    lattice = common.lattice_of(env)
    agent = jnp.arange(env.num_agents, dtype=jnp.int32)

    def act(state: OMQLearningState, obs: Any, env_state: Any, key: Array, deterministic: bool = True) -> Array:
        if env_state is not None:
            cell = env_state.uav_cell
        else:
            cell = common.cell_from_positions(obs.uav_positions_m, state.area, state.altitudes, lattice)
        s = common.cell_to_state(cell, lattice)
        ev = jnp.einsum("nkab,nkb->na", state.q[agent, :, s], frequencies(state.counts[agent, :, s]))
        return common.epsilon_greedy(key, ev, obs.action_mask, cfg.epsilon, deterministic)

    return act
