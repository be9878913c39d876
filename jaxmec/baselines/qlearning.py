"""Independent tabular Q-learning per UAV on its lattice position (the paper's ``qlearning`` baseline).

State of agent ``i``: its own lattice cell, flattened to ``s_i = (ix * G_y + iy) * G_h + ih``
(``S = G_x G_y G_h`` states). Action: the env's action set (``A``), epsilon-greedy over the
legal moves. Reward: the env's shared team reward (``EnvConfig.reward``). Update, per slot::

    delta = r + gamma * max_{a' legal at s'} Q_i(s', a') - Q_i(s, a)
    Q_i(s, a) <- Q_i(s, a) + lr * mean_b(delta)          # averaged over the B envs that visited (i, s, a)

(the paper's Eq. with ``lr = 0.01``, ``gamma = 0.9``, ``epsilon = 0.1``). The table is
``[N, S, A]`` (independent learners) or ``[1, S, A]`` shared by all agents
(``shared_table=True``, one table fed by every agent's experience). Truncation at ``T``
bootstraps (it is not a terminal state).

One training *iteration* = one synchronised episode of ``T`` slots in each of ``num_envs``
parallel envs (see :mod:`jaxmec.baselines.common`); the paper's 5000 sequential episodes
are ``ceil(5000 / B)`` iterations of experience (``iterations_for``).

Interface (mirrors :mod:`jaxmec.ppo`): :func:`make_init`, :func:`make_update_chunk`, :func:`make_act`.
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

#: Metrics of one iteration (the shared ones first).
METRIC_NAMES: tuple[str, ...] = common.BASE_METRICS + common.ROLLOUT_EXTRA + ("td_error", "epsilon")


@dataclasses.dataclass(frozen=True)
class QLearningConfig(common.EpsilonGreedySchedule):
    """Tabular Q-learning hyper-parameters (static, hashable, validated).

    Attributes:
      num_envs: ``B`` parallel envs per iteration.
      lr: learning rate (the paper: 0.01).
      gamma: discount (the paper: 0.9).
      epsilon: exploration probability (the paper: 0.1), uniform over legal actions.
      epsilon_final: epsilon after ``epsilon_decay_iters`` iterations (linear decay); ``None`` keeps it constant.
      epsilon_decay_iters: iterations of the linear decay (0: constant epsilon).
      shared_table: one Q-table for all agents instead of one per agent.
      batch_rule: how the B envs' TD errors are combined per (agent, state, action): ``mean`` (default) or
        ``visits`` (see :func:`jaxmec.baselines.common.batched_td_step`).
      q_init: initial Q value.
      total_episodes: episodes of experience of a full run (the paper: 5000); see :meth:`num_iterations`.
    """

    num_envs: int = 1024
    lr: float = 0.01
    gamma: float = 0.9
    epsilon: float = 0.1
    epsilon_final: float | None = None
    epsilon_decay_iters: int = 0
    shared_table: bool = False
    batch_rule: str = "mean"
    q_init: float = 0.0
    total_episodes: int = 5000

    def __post_init__(self) -> None:
        self.check_tabular_fields()
        common.check_bool("shared_table", self.shared_table)
        common.check_choice("batch_rule", self.batch_rule, common.BATCH_RULES)
        common.check_float("q_init", self.q_init)
        common.check_int("total_episodes", self.total_episodes, 1)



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


def make_init(env: Any, cfg: QLearningConfig) -> Callable[[Array, Any], QLearningState]:
    """``init(key, env_params) -> QLearningState`` for one seed."""
    n_tables = 1 if cfg.shared_table else env.num_agents
    shape = (n_tables, common.num_states(env), env.num_actions)

    def init(key: Array, env_params: Any) -> QLearningState:
        return QLearningState(
            q=jnp.full(shape, cfg.q_init, jnp.float32),
            area=jnp.asarray(env_params.trace.area, jnp.float32),
            altitudes=jnp.asarray(env_params.altitudes_m, jnp.float32),
            rng=jnp.asarray(key),
            update=jnp.zeros((), jnp.int32),
        )

    return init


def _agent_rows(env: Any, cfg: QLearningConfig) -> Array:
    return jnp.zeros((env.num_agents,), jnp.int32) if cfg.shared_table else jnp.arange(env.num_agents, dtype=jnp.int32)


def q_values(q: Array, rows: Array, s: Array) -> Array:
    """``Q[rows, s]``: ``[..., N, A]`` for states ``s [..., N]`` (``rows [N]`` maps agents to tables)."""
    return q[rows, s]


def make_update_iteration(env: Any, cfg: QLearningConfig) -> Callable[[QLearningState, Any], tuple]:
    """One iteration ``(state, env_params) -> (state, metrics scalars)``: an episode in B envs, learning every slot."""
    lattice = common.lattice_of(env)
    rows = _agent_rows(env, cfg)
    a_dim = env.num_actions
    s_dim = common.num_states(env)
    b = cfg.num_envs

    def iteration(state: QLearningState, env_params: Any) -> tuple[QLearningState, dict[str, Array]]:
        rng, k_ep = jax.random.split(state.rng)
        eps = cfg.epsilon_at(state.update)

        def policy(q: Array, es: Any, key: Array) -> Array:
            s = common.cell_to_state(es.uav_cell, lattice)  # [B, N]
            mask = jax.vmap(env.action_mask)(es.uav_cell)  # [B, N, A]
            return common.epsilon_greedy(key, q_values(q, rows, s), mask, eps)

        def learn(q: Array, es: Any, actions: Array, reward: Array, es2: Any, info: dict) -> tuple:
            s = common.cell_to_state(es.uav_cell, lattice)
            s2 = common.cell_to_state(es2.uav_cell, lattice)
            mask2 = jax.vmap(env.action_mask)(es2.uav_cell)
            v2 = jnp.where(mask2, q_values(q, rows, s2), -jnp.inf).max(-1)  # [B, N]
            q_sa = jnp.take_along_axis(q_values(q, rows, s), actions[..., None], axis=-1)[..., 0]
            td = reward[:, None] + cfg.gamma * v2 - q_sa  # [B, N]
            idx = (rows[None, :] * s_dim + s) * a_dim + actions
            q = common.batched_td_step(q, idx.reshape(-1), td.reshape(-1), cfg.lr, cfg.batch_rule)
            return q, {"td_error": jnp.mean(jnp.abs(td))}

        q, metrics = common.episode_rollout(env, env_params, b, k_ep, state.q, policy, learn)
        metrics["epsilon"] = eps
        assert set(metrics) == set(METRIC_NAMES)
        return state.replace(q=q, rng=rng, update=state.update + 1), metrics

    return iteration


def make_update_chunk(
    env: Any, cfg: QLearningConfig, chunk: int
) -> Callable[[QLearningState, Any], tuple[QLearningState, dict[str, Array]]]:
    """``chunk`` iterations in one ``lax.scan``: ``(state, env_params) -> (state, metrics [chunk])``.

    Not jitted here (the runner wraps it in ``jax.jit(jax.vmap(...))`` over seeds).
    """
    common.check_int("chunk", chunk, 1)
    it = make_update_iteration(env, cfg)

    def run(state: QLearningState, env_params: Any) -> tuple[QLearningState, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: it(s, env_params), state, None, length=chunk)

    return run


def make_act(env: Any, cfg: QLearningConfig, env_params: Any = None) -> Callable[..., Array]:
    """``act(state, obs, env_state, key, deterministic) -> actions [N]`` int32 for one env.

    The agent's cell comes from ``env_state.uav_cell`` or, if ``env_state`` is ``None``,
    is decoded from ``obs.uav_positions_m`` (so the policy also runs from the observation
    alone). Legal moves: ``obs.action_mask``. ``deterministic``: greedy (ties to ``stay``);
    else epsilon-greedy with ``cfg.epsilon``. ``env_params`` is unused (uniform signature).
    """
    lattice = common.lattice_of(env)
    rows = _agent_rows(env, cfg)

    def act(state: QLearningState, obs: Any, env_state: Any, key: Array, deterministic: bool = True) -> Array:
        if env_state is not None:
            cell = env_state.uav_cell
        else:
            cell = common.cell_from_positions(obs.uav_positions_m, state.area, state.altitudes, lattice)
        s = common.cell_to_state(cell, lattice)
        return common.epsilon_greedy(key, q_values(state.q, rows, s), obs.action_mask, cfg.epsilon, deterministic)

    return act


def greedy_path(env: Any, q: Array, cell: Array, steps: int, shared_table: bool = False) -> Array:
    """Cells ``[steps + 1, N, 3]`` visited by the greedy policy of ``q`` from ``cell [N, 3]`` (no env needed)."""
    lattice = common.lattice_of(env)
    rows = jnp.zeros((env.num_agents,), jnp.int32) if shared_table else jnp.arange(env.num_agents, dtype=jnp.int32)

    def body(c: Array, _: None) -> tuple[Array, Array]:
        a = common.first_max_index(q[rows, common.cell_to_state(c, lattice)], env.action_mask(c))
        nxt = env.move(c, a)
        return nxt, nxt

    _, path = jax.lax.scan(body, jnp.asarray(cell, jnp.int32), None, length=steps)
    return jnp.concatenate([jnp.asarray(cell, jnp.int32)[None], path], axis=0)
