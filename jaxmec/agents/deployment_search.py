"""Q-learning deployment (the paper's section III-J): find good initial 3-D lattice cells (docs/model.md).

The paper deploys the UAVs "at the farthest points from the BS" and then lets Q-learning
"explore to the best initial position to get the maximum MOS". Here the slot is *frozen*
at one trace frame (``seed``, ``frame``): the vehicles do not move, so the search is a
deterministic MDP over the UAVs' lattice cells.

* Start of every search episode: the env's initial deployment (``EnvConfig.deployment``;
  ``margin`` = the paper's farthest points) for that frame.
* Agents: independent tabular Q-learners, one per UAV, state = own lattice cell
  (``S = G_x G_y G_h``), actions = ``cfg.action_set`` (default ``full27``: stay or one of
  the 26 neighbours, the paper's 3-D move set; moves off the lattice are masked).
* Reward (shared): the mean-MOS gain of the slot, ``(total_MOS(t+1) - total_MOS(t)) / present``.
  With discount ``gamma``, the discounted sum of gains telescopes into a discounted
  average of MOS *levels*, so the learners seek the best configuration quickly.
* B searches run in parallel (vmapped), with the TD errors averaged per
  (agent, state, action) as in :mod:`jaxmec.agents.qlearning`.
* Result: the best joint configuration found, i.e. the highest total MOS among every
  configuration visited during training and the final deterministic rollout of the learned
  tables (the argmax move every slot) from the initial deployment.

Use it as an initial deployment through ``reset_to``::

    cells = qlearning_deployment(env, params, key, seed=0, frame=0)      # [N, 3] int32
    obs, state = env.reset_to(key, cells, 0, 0, params)                 # an episode starting there

or, for every episode of a training run, with ``EnvConfig.deployment = "qlearning"``
(``jaxmec train --set env.deployment=qlearning``): the experiment calls
:func:`fill_deployment_cells`, which searches over ``num_frames`` episode-start frames of the
*training* trace seeds at once (the objective is the total MOS averaged over those frames, so
the cells suit episodes that start anywhere) and stores the cells in
``EnvParams.deployment_cells``; ``reset`` then starts every episode there (training,
``jaxmec eval`` and every reference policy alike). ``seed`` and ``frame`` may be ``[F]``
arrays for that averaged objective.
"""

from __future__ import annotations

import dataclasses
import weakref
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec.agents import tabular
from jaxmec.errors import ConfigError
from jaxmec.sim import deployment, lattice, physics
from jaxmec.sim.config import ACTION_SETS, CELL_DEPLOYMENTS
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams, map_view
from jaxmec.validation import Validated, setting

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class DeploymentConfig(Validated):
    """Hyper-parameters of the deployment search (static, validated).

    Attributes:
      num_envs: parallel searches ``B``.
      num_iterations: search episodes per parallel search.
      episode_slots: moves per search episode (enough to cross the lattice: >= G_x).
      lr: learning rate (0.1: a short search of a deterministic problem; the paper's Q-learning uses 0.01).
      gamma: discount (the paper: 0.9).
      epsilon: exploration probability.
      action_set: the moves (``full27`` by default: 3-D, the paper's 26 directions + stay).
      batch_rule: ``mean`` or ``visits`` (see :func:`jaxmec.agents.tabular.batched_td_step`).
      num_frames: episode-start frames the objective averages over (:func:`fill_deployment_cells`).
    """

    num_envs: int = setting(256, lo=1, hi=1 << 20)
    num_iterations: int = setting(40, lo=1)
    episode_slots: int = setting(30, lo=1)
    lr: float = setting(0.1, lo=0.0, hi=1.0, lo_open=True)
    gamma: float = setting(0.9, lo=0.0, hi=1.0)
    epsilon: float = setting(0.1, lo=0.0, hi=1.0)
    action_set: str = setting("full27", choices=tuple(ACTION_SETS))
    batch_rule: str = setting("mean", choices=tabular.BATCH_RULES)
    num_frames: int = setting(8, lo=1)

    def check(self) -> None:
        if self.gamma >= 1.0:
            raise ConfigError(f"gamma: expected a discount in [0, 1), got {self.gamma}")


@struct.dataclass
class DeploymentResult:
    """Outcome of :func:`deployment_search`.

    Attributes:
      cells: ``[N, 3]`` int32 the best configuration found (what :func:`qlearning_deployment` returns).
      total_mos: float32 its total MOS in the frozen frame.
      deterministic_cells: ``[N, 3]`` int32 where the learned deterministic policy (the argmax of the tables)
        ends from the initial deployment.
      deterministic_total_mos: float32 the total MOS there.
      initial_cells: ``[N, 3]`` int32 the initial deployment the search started from.
      initial_total_mos: float32 its total MOS.
      curve: ``[num_iterations]`` float32 mean final total MOS of the search episodes.
      q: ``[N, S, A]`` float32 the learned tables.
    """

    cells: Array
    total_mos: Array
    deterministic_cells: Array
    deterministic_total_mos: Array
    initial_cells: Array
    initial_total_mos: Array
    curve: Array
    q: Array


def deployment_search(
    env: UAVMecEnv,
    env_params: EnvParams,
    key: Array,
    seed: int | Array = 0,
    frame: int | Array = 0,
    cfg: DeploymentConfig | None = None,
) -> DeploymentResult:
    """Run the Q-learning deployment search (jitted internally); see the module docstring."""
    tabular.require_area_frame(env.config.frame, "the Q-learning deployment search")
    cfg = cfg or DeploymentConfig()
    seeds, frames = jnp.broadcast_arrays(
        jnp.atleast_1d(jnp.asarray(seed, jnp.int32)), jnp.atleast_1d(jnp.asarray(frame, jnp.int32))
    )
    if seeds.ndim != 1:
        raise ConfigError(f"seed/frame: expected scalars or [F] arrays, got shape {list(seeds.shape)}")
    return _search_fn(env, cfg)(key, seeds, frames, env_params)


def qlearning_deployment(
    env: UAVMecEnv,
    env_params: EnvParams,
    key: Array,
    seed: int | Array = 0,
    frame: int | Array = 0,
    cfg: DeploymentConfig | None = None,
) -> Array:
    """``[N, 3]`` int32 initial lattice cells found by Q-learning for trace ``seed`` at ``frame``.

    Pass them to ``env.reset_to(key, cells, seed, frame, params)``.
    """
    return deployment_search(env, env_params, key, seed, frame, cfg).cells


def fill_deployment_cells(
    env: UAVMecEnv,
    env_params: EnvParams,
    key: Array,
    cfg: DeploymentConfig | None = None,
) -> tuple[Any, DeploymentResult]:
    """``(env_params with deployment_cells set, search result)`` for ``deployment="qlearning"``.

    The search starts from the ``margin`` deployment and averages the total MOS over
    ``cfg.num_frames`` episode-start frames spread evenly over the trace seeds of ``env_params``
    and over the frames an episode may start at (``[0, T - episode_slots)``).
    """
    cfg = cfg or DeploymentConfig()
    num_frames = cfg.num_frames
    s_dim, t_dim = env.num_trace_seeds, env.num_frames
    last = max(t_dim - env.config.episode_slots - 1, 0)
    seeds = jnp.arange(num_frames, dtype=jnp.int32) % s_dim
    frames = jnp.round(jnp.linspace(0.0, float(last), num_frames)).astype(jnp.int32)
    result = deployment_search(env, env_params, key, seeds, frames, cfg)
    return dataclasses.replace(env_params, deployment_cells=result.cells), result


def _start_cells(env: UAVMecEnv, key: Array, seed: Array, frame: Array, params: Any) -> Array:
    """The env's initial deployment (on ``seed``'s map), or ``margin`` when it is the one being searched for."""
    params = map_view(params, seed)
    if env.config.deployment in CELL_DEPLOYMENTS and tuple(np.shape(params.deployment_cells)) != (env.num_agents, 3):
        return deployment.margin_deployment(env.config, params)
    return deployment.initial_cells(env.config, key, seed, frame, params)


_CACHE: weakref.WeakKeyDictionary[Any, dict[DeploymentConfig, Any]] = weakref.WeakKeyDictionary()


def _search_fn(env: UAVMecEnv, cfg: DeploymentConfig) -> Any:
    per_env = _CACHE.setdefault(env, {})
    if cfg not in per_env:
        per_env[cfg] = jax.jit(_make_search(env, cfg))
    return per_env[cfg]


@dataclasses.dataclass(frozen=True)
class _Moves:
    """The searched lattice's static facts: its moves ``deltas [A, 3]``, bounds and sizes."""

    lat: Any
    deltas: Array
    lmax: Array
    agent: Array
    s_dim: int
    a_dim: int

    def mask(self, cell: Array) -> Array:
        """``[..., N, 3] -> [..., N, A]``: the moves that stay on the lattice."""
        nxt = cell[..., None, :] + self.deltas
        return ((nxt >= 0) & (nxt <= self.lmax)).all(-1)

    def state(self, cells: Array) -> Array:
        """``[..., N, 3] -> [..., N]`` the tabular state of each UAV's cell."""
        return lattice.cell_to_state(cells, self.lat)


def _total_mos_fn(env: UAVMecEnv, seeds: Array, frames: Array, params: Any) -> Any:
    """``cells [B, N, 3] -> [B]``: the total MOS of each deployment, averaged over the ``(seeds, frames)``."""
    k_eval = jax.random.PRNGKey(0)

    def total_one(c: Array) -> Array:
        def one_frame(s: Array, f: Array) -> Array:
            return physics.simulate_slot(env.config, k_eval, c, s, f, params).metrics["total_mos"]

        return jax.vmap(one_frame)(seeds, frames).mean()

    return jax.vmap(total_one)


def _td_slot(mv: _Moves, cfg: DeploymentConfig, total: Any, n_present: Array, c: tuple, k: Array) -> tuple:
    """One slot of the ``B`` search envs: epsilon-greedy moves, the total-MOS change per present vehicle as the
    reward, one batched TD step of the shared Q-table, and the best deployment seen so far."""
    q, cells, tot, best_tot, best_cells = c
    agent = mv.agent
    s = mv.state(cells)  # [B, N]
    a = tabular.epsilon_greedy(k, q[agent, s], mv.mask(cells), cfg.epsilon)
    cells2 = jnp.clip(cells + mv.deltas[a], 0, mv.lmax)
    tot2 = total(cells2)  # [B]
    r = (tot2 - tot) / n_present
    s2 = mv.state(cells2)
    v2 = jnp.where(mv.mask(cells2), q[agent, s2], -jnp.inf).max(-1)
    q_sa = jnp.take_along_axis(q[agent, s], a[..., None], axis=-1)[..., 0]
    td = r[:, None] + cfg.gamma * v2 - q_sa
    idx = (agent[None, :] * mv.s_dim + s) * mv.a_dim + a
    q = tabular.batched_td_step(q, idx.reshape(-1), td.reshape(-1), cfg.lr, cfg.batch_rule)
    i = lattice.first_max_index(tot2, jnp.ones(tot2.shape, bool))
    better = tot2[i] > best_tot
    best_tot = jnp.where(better, tot2[i], best_tot)
    best_cells = jnp.where(better, cells2[i], best_cells)
    return q, cells2, tot2, best_tot, best_cells


def _greedy_cells(mv: _Moves, q: Array, cells0: Array, slots: int) -> Array:
    """Where the Q-table's greedy moves lead from ``cells0`` in ``slots`` slots."""

    def move(c: Array, _: None) -> tuple[Array, None]:
        a = lattice.first_max_index(q[mv.agent, mv.state(c)], mv.mask(c))
        return jnp.clip(c + mv.deltas[a], 0, mv.lmax), None

    return jax.lax.scan(move, cells0, None, length=slots)[0]


def _make_search(env: UAVMecEnv, cfg: DeploymentConfig) -> Any:
    n = env.num_agents
    deltas = jnp.asarray(ACTION_SETS[cfg.action_set])
    mv = _Moves(
        lat=env.config.lattice,
        deltas=deltas,
        lmax=lattice.lattice_max(env.config),
        agent=jnp.arange(n, dtype=jnp.int32),
        s_dim=lattice.num_states(env.config),
        a_dim=int(deltas.shape[0]),
    )
    b = cfg.num_envs

    def search(key: Array, seeds: Array, frames: Array, params: Any) -> DeploymentResult:
        # seeds, frames: [F]; the objective is the total MOS averaged over the F frames.
        total = _total_mos_fn(env, seeds, frames, params)
        present = params.trace.present[seeds, frames].sum(-1).astype(jnp.float32)  # [F]
        n_present = jnp.maximum(present.mean(), 1.0)
        k_init, k_loop = jax.random.split(key)
        cells0 = _start_cells(env, k_init, seeds[0], frames[0], params)  # [N, 3]
        tot0 = total(cells0[None])[0]

        def iteration(carry: tuple, k: Array) -> tuple[tuple, Array]:
            q, best_tot, best_cells = carry
            cells = jnp.broadcast_to(cells0, (b, n, 3))
            (q, cells, tot, best_tot, best_cells), _ = jax.lax.scan(
                lambda c, kk: (_td_slot(mv, cfg, total, n_present, c, kk), None),
                (q, cells, jnp.full((b,), tot0), best_tot, best_cells),
                jax.random.split(k, cfg.episode_slots),
            )
            return (q, best_tot, best_cells), jnp.mean(tot)

        q0 = jnp.zeros((n, mv.s_dim, mv.a_dim), jnp.float32)
        (q, best_tot, best_cells), curve = jax.lax.scan(
            iteration, (q0, tot0, cells0), jax.random.split(k_loop, cfg.num_iterations)
        )
        g_cells = _greedy_cells(mv, q, cells0, cfg.episode_slots)
        g_tot = total(g_cells[None])[0]
        use_g = g_tot >= best_tot
        return DeploymentResult(
            cells=jnp.where(use_g, g_cells, best_cells),
            total_mos=jnp.maximum(g_tot, best_tot),
            deterministic_cells=g_cells,
            deterministic_total_mos=g_tot,
            initial_cells=cells0,
            initial_total_mos=tot0,
            curve=curve,
            q=q,
        )

    return search
