"""Independent tabular Q-learning per UAV on its lattice position (the paper's ``qlearning`` baseline).

State of agent ``i``: its own lattice cell, flattened to ``s_i = (ix * G_y + iy) * G_h + ih``
(``S = G_x G_y G_h`` states). Action: the env's action set (``A``), epsilon-greedy over the
legal moves. Reward: the env's team reward (``EnvConfig.reward``). Update, per slot::

    delta = r + gamma * max_{a' legal at s'} Q_i(s', a') - Q_i(s, a)
    Q_i(s, a) <- Q_i(s, a) + lr * mean_b(delta)          # averaged over the B envs that visited (i, s, a)

(the paper's Eq. with ``lr = 0.01``, ``gamma = 0.9``, ``epsilon = 0.1``). The table is
``[N, S, A]`` (independent learners) or ``[1, S, A]`` shared by all agents
(``shared_table=True``, one table fed by every agent's experience). Truncation at ``T``
bootstraps (it is not a terminal state).

One training *iteration* = one synchronised episode of ``T`` slots in each of ``num_envs``
parallel envs (:func:`jaxmec.agents.base.synchronised_episode`); the paper's 5000 sequential
episodes are ``ceil(5000 / B)`` iterations of experience.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
from flax import struct

from jaxmec.agents import tabular
from jaxmec.agents.base import MOVE_RATE, TRAINING_METRICS, Algorithm, chunk_of, synchronised_episode
from jaxmec.errors import ConfigError
from jaxmec.sim import lattice
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams, map_view
from jaxmec.sim.rollout import Policy, Step
from jaxmec.sim.types import EnvState, Observation
from jaxmec.validation import Validated, setting

Array = jax.Array

#: Metrics of one iteration (the shared ones first).
METRIC_NAMES: tuple[str, ...] = (*TRAINING_METRICS, MOVE_RATE, "td_error", "epsilon")


@dataclasses.dataclass(frozen=True)
class QLearningConfig(tabular.EpsilonSchedule, Validated):
    """Tabular Q-learning hyper-parameters (static, hashable, validated).

    Attributes:
      num_envs: ``B`` parallel envs per iteration (``None``: the training run's ``ppo.num_envs``).
      lr: learning rate (the paper: 0.01).
      gamma: discount (the paper: 0.9).
      epsilon: exploration probability (the paper: 0.1), uniform over legal actions.
      epsilon_final: epsilon after ``epsilon_decay_iters`` iterations (linear decay); ``None`` keeps it constant.
      epsilon_decay_iters: iterations of the linear decay (0: constant epsilon).
      shared_table: one Q-table for all agents instead of one per agent.
      batch_rule: how the B envs' TD errors are combined per (agent, state, action): ``mean`` (default) or
        ``visits`` (see :func:`jaxmec.agents.tabular.batched_td_step`).
      q_init: initial Q value.
    """

    num_envs: int | None = setting(None, lo=1, hi=1 << 20)
    lr: float = setting(0.01, lo=0.0, hi=1.0, lo_open=True)
    gamma: float = setting(0.9, lo=0.0, hi=1.0)
    epsilon: float = setting(0.1, lo=0.0, hi=1.0)
    epsilon_final: float | None = setting(None, lo=0.0, hi=1.0)
    epsilon_decay_iters: int = setting(0, lo=0)
    shared_table: bool = False
    batch_rule: str = setting("mean", choices=tabular.BATCH_RULES)
    q_init: float = 0.0

    def check(self) -> None:
        self.check_discount()


@struct.dataclass
class QLearningState:
    """One seed's Q-learning state.

    Attributes:
      q: ``[N, S, A]`` float32 (``[1, S, A]`` with ``shared_table``).
      area: ``[2]`` float32 area (m), to decode cells from ``obs.uav_positions_m``.
      altitudes: ``[G_h]`` float32 lattice levels (m), idem.
      rng: raw ``uint32[2]`` PRNG key.
      update: int32 iterations done.
    """

    q: Array
    area: Array
    altitudes: Array
    rng: Array
    update: Array


def agent_rewards(reward: Array) -> Array:
    """``[B, N]`` per-agent rewards: the difference rewards as they are, the team reward ``[B]`` broadcast."""
    return reward if reward.ndim == 2 else reward[:, None]


def _num_envs(cfg: QLearningConfig) -> int:
    if cfg.num_envs is None:
        raise ConfigError("num_envs: set QLearningConfig.num_envs (the experiment fills it from ppo.num_envs)")
    return cfg.num_envs


def _agent_rows(n: int, cfg: QLearningConfig) -> Array:
    return jnp.zeros((n,), jnp.int32) if cfg.shared_table else jnp.arange(n, dtype=jnp.int32)


def q_values(q: Array, rows: Array, s: Array) -> Array:
    """``Q[rows, s]``: ``[..., N, A]`` for states ``s [..., N]`` (``rows [N]`` maps agents to tables)."""
    return q[rows, s]


def make_init(env: UAVMecEnv, cfg: QLearningConfig) -> Any:
    """``init(key, env_params) -> QLearningState`` for one seed."""
    n_tables = 1 if cfg.shared_table else env.num_agents
    shape = (n_tables, lattice.num_states(env.config), env.num_actions)

    def init(key: Array, env_params: EnvParams) -> QLearningState:
        return QLearningState(
            q=jnp.full(shape, cfg.q_init, jnp.float32),
            area=jnp.asarray(env_params.trace.area, jnp.float32),
            altitudes=jnp.asarray(env_params.altitudes_m, jnp.float32),
            rng=jnp.asarray(key),
            update=jnp.zeros((), jnp.int32),
        )

    return init


def make_iteration(env: UAVMecEnv, cfg: QLearningConfig) -> Any:
    """One iteration ``(state, env_params) -> (state, metrics scalars)``: an episode in B envs, learning every slot."""
    ecfg = env.config
    lat = ecfg.lattice
    rows = _agent_rows(env.num_agents, cfg)
    a_dim = env.num_actions
    s_dim = lattice.num_states(ecfg)
    b = _num_envs(cfg)

    def iteration(state: QLearningState, env_params: EnvParams) -> tuple[QLearningState, dict[str, Array]]:
        rng, k_ep = jax.random.split(state.rng)
        eps = cfg.epsilon_at(state.update)

        def act(q: Array, obs: Observation, es: Any, key: Array) -> tuple[Array, None]:
            s = lattice.cell_to_state(es.uav_cell, lat)  # [B, N]
            return tabular.epsilon_greedy(key, q_values(q, rows, s), obs.action_mask, eps), None

        def learn(q: Array, step: Step) -> tuple[Array, dict[str, Array]]:
            es, es2, actions = step.env_state, step.next_env_state, step.actions
            s = lattice.cell_to_state(es.uav_cell, lat)
            s2 = lattice.cell_to_state(es2.uav_cell, lat)
            mask2 = lattice.action_mask(ecfg, es2.uav_cell)
            v2 = jnp.where(mask2, q_values(q, rows, s2), -jnp.inf).max(-1)  # [B, N]
            q_sa = jnp.take_along_axis(q_values(q, rows, s), actions[..., None], axis=-1)[..., 0]
            td = agent_rewards(step.reward) + cfg.gamma * v2 - q_sa  # [B, N]
            idx = (rows[None, :] * s_dim + s) * a_dim + actions
            q = tabular.batched_td_step(q, idx.reshape(-1), td.reshape(-1), cfg.lr, cfg.batch_rule)
            return q, {"td_error": jnp.mean(jnp.abs(td))}

        q, metrics = synchronised_episode(env, env_params, k_ep, b, state.q, act, learn)
        metrics["epsilon"] = eps
        return dataclasses.replace(state, q=q, rng=rng, update=state.update + 1), metrics

    return iteration


def policy_area(state_area: Array, env_state: EnvState, env_params: EnvParams) -> Array:
    """``[2]`` area (m) that decodes the UAVs' cells from ``obs.uav_positions_m``: that of the env the
    policy plays in (``env_params``; several maps: ``env_state``'s trace seed's map), else ``state_area``
    (the training env's, stored at init), so a table trained on one map plays on another."""
    if env_params is None:
        return state_area
    if env_params.maps is None:
        return env_params.trace.area
    if env_state is None:
        raise ConfigError("the Q-learning policy on a multi-map env needs env_state (its trace seed's map)")
    return map_view(env_params, env_state.trace_seed).trace.area


def make_policy(env: UAVMecEnv, cfg: QLearningConfig, deterministic: bool = True) -> Policy:
    """The learned policy (a :data:`~jaxmec.sim.rollout.Policy`): deterministic, the argmax of the tables (ties
    to ``stay``), or epsilon-greedy exploration with ``cfg.epsilon`` (``deterministic=False``). Reads only the
    observation: the cell is decoded from ``obs.uav_positions_m`` (with the map's area, :func:`policy_area`), the
    legal moves from ``obs.action_mask``."""
    lat = env.config.lattice
    rows = _agent_rows(env.num_agents, cfg)

    def policy(
        state: QLearningState, obs: Observation, env_state: EnvState, env_params: EnvParams, key: Array
    ) -> Array:
        area = policy_area(state.area, env_state, env_params)
        cell = lattice.cells_from_positions(obs.uav_positions_m, area, state.altitudes, lat)
        s = lattice.cell_to_state(cell, lat)
        return tabular.epsilon_greedy(key, q_values(state.q, rows, s), obs.action_mask, cfg.epsilon, deterministic)

    return policy


def build(env: UAVMecEnv, env_params: EnvParams, total_steps: int, cfg: QLearningConfig) -> Algorithm[QLearningState]:
    """The ``qlearning`` :class:`~jaxmec.agents.base.Algorithm` for ``total_steps`` env slots per seed."""
    tabular.require_area_frame(env.config.frame, "qlearning")
    steps = _num_envs(cfg) * env.config.episode_slots
    it = make_iteration(env, cfg)
    return Algorithm(
        name="qlearning",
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
