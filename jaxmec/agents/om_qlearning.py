"""Opponent-modelling Q-learning (a Claus & Boutilier joint-action learner), pairwise-factorised.

Each agent ``i`` (state ``s_i``: its own lattice cell, as in :mod:`jaxmec.agents.qlearning`)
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
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec.agents import tabular
from jaxmec.agents.base import MOVE_RATE, TRAINING_METRICS, Algorithm, chunk_of, synchronised_episode
from jaxmec.agents.qlearning import QLearningConfig, agent_rewards, policy_area
from jaxmec.errors import ConfigError
from jaxmec.sim import lattice
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.rollout import Policy, Step
from jaxmec.sim.types import EnvState, Observation
from jaxmec.validation import setting

Array = jax.Array

#: Metrics of one iteration (the shared ones first).
METRIC_NAMES: tuple[str, ...] = (*TRAINING_METRICS, MOVE_RATE, "td_error", "epsilon", "model_entropy")


@dataclasses.dataclass(frozen=True)
class OMQLearningConfig(QLearningConfig):
    """Opponent-modelling Q-learning hyper-parameters (static, hashable, validated).

    Attributes: those of :class:`~jaxmec.agents.qlearning.QLearningConfig` (``shared_table`` must stay
    False: every agent models its own opponents) plus ``freq_prior``: the initial count of every
    opponent action (Laplace prior; > 0, so frequencies start uniform and are always defined).
    """

    freq_prior: float = setting(1.0, lo=0.0, lo_open=True)

    def check(self) -> None:
        super().check()
        if self.shared_table:
            raise ConfigError("shared_table: opponent-modelling Q-learning keeps one table per agent")


@struct.dataclass
class OMQLearningState:
    """One seed's opponent-modelling Q-learning state.

    Attributes:
      q: ``[N, K, S, A, A]`` float32 pairwise tables ``Q_ij(s_i, a_i, a_j)`` (``K = max(N - 1, 1)``).
      counts: ``[N, K, S, A]`` float32 opponent-action counts ``C_ij(s_i, a_j)`` (prior included).
      area, altitudes, rng, update: as :class:`~jaxmec.agents.qlearning.QLearningState`.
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


def make_init(env: UAVMecEnv, cfg: OMQLearningConfig) -> Any:
    """``init(key, env_params) -> OMQLearningState`` for one seed."""
    n, a = env.num_agents, env.num_actions
    k = max(n - 1, 1)
    s = lattice.num_states(env.config)

    def init(key: Array, env_params: EnvParams) -> OMQLearningState:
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


def check_num_envs(cfg: OMQLearningConfig) -> int:
    """``cfg.num_envs``; ConfigError when it is unset."""
    if cfg.num_envs is None:
        raise ConfigError("num_envs: set OMQLearningConfig.num_envs (the experiment fills it from ppo.num_envs)")
    return cfg.num_envs


def make_iteration(env: UAVMecEnv, cfg: OMQLearningConfig) -> Any:
    """One iteration ``(state, env_params) -> (state, metrics scalars)``: an episode in B envs, learning every slot."""
    ecfg = env.config
    lat = ecfg.lattice
    n, a_dim = env.num_agents, env.num_actions
    k_dim = max(n - 1, 1)
    s_dim = lattice.num_states(ecfg)
    opp = jnp.asarray(opponents(n))
    agent = jnp.arange(n, dtype=jnp.int32)
    b = check_num_envs(cfg)

    def iteration(state: OMQLearningState, env_params: EnvParams) -> tuple[OMQLearningState, dict[str, Array]]:
        rng, k_ep = jax.random.split(state.rng)
        eps = cfg.epsilon_at(state.update)

        def act(carry: tuple, obs: Observation, es: Any, key: Array) -> tuple[Array, None]:
            q, counts = carry
            ev = expected_values(q, counts)  # [N, S, A]
            s = lattice.cell_to_state(es.uav_cell, lat)  # [B, N]
            return tabular.epsilon_greedy(key, ev[agent, s], obs.action_mask, eps), None

        def learn(carry: tuple, step: Step) -> tuple:
            q, counts = carry
            es, es2, actions = step.env_state, step.next_env_state, step.actions
            s = lattice.cell_to_state(es.uav_cell, lat)  # [B, N]
            s2 = lattice.cell_to_state(es2.uav_cell, lat)
            mask2 = lattice.action_mask(ecfg, es2.uav_cell)
            ev = expected_values(q, counts)
            v2 = jnp.where(mask2, ev[agent, s2], -jnp.inf).max(-1)  # [B, N]
            a_opp = _opponent_actions(actions, opp, n)  # [B, N, K]
            kk = jnp.arange(k_dim, dtype=jnp.int32)
            # Flat indices of (i, k, s_i, a_i, a_opp) and of (i, k, s_i, a_opp).
            base = (agent[None, :, None] * k_dim + kk[None, None, :]) * s_dim + s[..., None]  # [B, N, K]
            q_idx = (base * a_dim + actions[..., None]) * a_dim + a_opp
            pred = q.reshape(-1)[q_idx].sum(-1)  # [B, N]
            td = agent_rewards(step.reward) + cfg.gamma * v2 - pred  # [B, N]
            td_k = jnp.broadcast_to(td[..., None], q_idx.shape)
            q = tabular.batched_td_step(
                q, q_idx.reshape(-1), td_k.reshape(-1), cfg.lr, cfg.batch_rule, scale=1.0 / k_dim
            )
            c_idx = (base * a_dim + a_opp).reshape(-1)
            counts = (
                counts.reshape(-1)
                + jax.ops.segment_sum(jnp.ones(c_idx.shape, jnp.float32), c_idx, num_segments=counts.size)
            ).reshape(counts.shape)
            return (q, counts), {"td_error": jnp.mean(jnp.abs(td))}

        (q, counts), metrics = synchronised_episode(env, env_params, k_ep, b, (state.q, state.counts), act, learn)
        f = frequencies(counts)
        metrics["epsilon"] = eps
        metrics["model_entropy"] = jnp.mean(-(f * jnp.log(f)).sum(-1))
        return dataclasses.replace(state, q=q, counts=counts, rng=rng, update=state.update + 1), metrics

    return iteration


def make_policy(env: UAVMecEnv, cfg: OMQLearningConfig, deterministic: bool = True) -> Policy:
    """The learned policy: deterministic, the argmax of ``EV_i`` (ties to ``stay``), or epsilon-greedy exploration
    with ``cfg.epsilon`` (``deterministic=False``); the cell is decoded from ``obs.uav_positions_m``."""
    lat = env.config.lattice
    agent = jnp.arange(env.num_agents, dtype=jnp.int32)

    def policy(
        state: OMQLearningState, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array
    ) -> Array:
        area = policy_area(state.area, env_state, env_params)
        cell = lattice.cells_from_positions(obs.uav_positions_m, area, state.altitudes, lat)
        s = lattice.cell_to_state(cell, lat)
        ev = jnp.einsum("nkab,nkb->na", state.q[agent, :, s], frequencies(state.counts[agent, :, s]))
        return tabular.epsilon_greedy(key, ev, obs.action_mask, cfg.epsilon, deterministic)

    return policy


def build(
    env: UAVMecEnv, env_params: EnvParams, total_steps: int, cfg: OMQLearningConfig
) -> Algorithm[OMQLearningState]:
    """The ``om-qlearning`` :class:`~jaxmec.agents.base.Algorithm` for ``total_steps`` env slots per seed."""
    tabular.require_area_frame(env.config.frame, "om-qlearning")
    it = make_iteration(env, cfg)
    steps = check_num_envs(cfg) * env.config.episode_slots
    return Algorithm(
        name="om-qlearning",
        init=make_init(env, cfg),
        make_chunk=lambda k: chunk_of(it, k),
        policy=make_policy(env, cfg, True),
        sampled_policy=make_policy(env, cfg, False),
        policy_params=lambda state: state,
        num_updates=max(1, int(total_steps) // steps),
        steps_per_update=steps,
        metric_names=METRIC_NAMES,
        loss_names=("td_error",),
        describe={"config": dataclasses.asdict(cfg)},
    )
