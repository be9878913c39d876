"""The functional multi-UAV MEC environment (docs/model.md), gymnax style.

```python
env = UAVMecEnv(EnvConfig(num_uavs=5), trace_bank)
params = env.default_params()
obs, state = env.reset(key, params)
obs, state, reward, terminated, truncated, info = env.step(key, state, actions, params)
```

Every method is a pure function of its arguments (the env object holds only static
configuration), so ``jax.vmap(env.step, in_axes=(0, 0, 0, None))`` runs thousands of envs in
one compiled program and ``in_axes`` over params sweeps physical parameters without
recompiling. The pieces live in their own modules: `lattice` (moves),
`deployment` (initial cells), `physics` (the slot),
`observation` and `reward`.

Slot semantics: ``step`` moves every UAV one lattice step (moves off the lattice are
clipped: the UAV stays on the boundary), advances the trace one frame, associates vehicles
(max-SNR), computes rates and MOS, and returns the reward and the new observation. After
``T`` slots the episode is truncated and ``step`` resets automatically;
``info["final_obs"]`` then holds the last observation of the finished episode.

Several maps: over a `MapSet` (``UAVMecEnv(config, maps)``) the env
replays the combined bank; ``reset`` draws a map uniformly, then one of its trace seeds, and every
slot sees its seed's map (`map_view`: area, BS, blocks). The observation
shapes do not depend on the map (the area frame's raster and lattice cover each map's own area; the metric
frame's lattice is the largest map's, with the cells beyond a smaller map's edges masked).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.sim import deployment, lattice, observation, physics, reward
from jaxmec.sim.config import CELL_DEPLOYMENTS, EnvConfig, failure_spec
from jaxmec.sim.params import EnvParams, PhysicalParams, draw_trace_seed, make_params, map_view
from jaxmec.sim.types import EnvState, Observation
from jaxmec.traces.multimap import MapSet
from jaxmec.traces.schema import TraceBank

Array = jax.Array
StepResult = tuple[Observation, EnvState, Array, Array, Array, dict[str, Any]]


class UAVMecEnv:
    """UAV-assisted MEC environment over a precomputed trace bank.

    Args:
      config: static configuration (validated).
      trace: the traffic, a `TraceBank` (numpy or jax arrays), or a
        `MapSet` of several maps (``self.maps``; ``self.trace`` is then
        the combined bank).
    """

    def __init__(self, config: EnvConfig, trace: TraceBank | MapSet) -> None:
        if not isinstance(config, EnvConfig):
            raise ConfigError(f"config: expected an EnvConfig, got {type(config).__name__}")
        self.maps = trace if isinstance(trace, MapSet) else None
        """The `MapSet` of a multi-map env; ``None`` for one map."""
        if self.maps is not None:
            trace = self.maps.bank
            if config.deployment in CELL_DEPLOYMENTS:
                raise ConfigError(
                    f"deployment: {config.deployment!r} gives one set of lattice cells, but the scenario has "
                    f"{self.maps.num_maps} maps ({', '.join(self.maps.names)}); use margin, random or kmeans"
                )
        if not isinstance(trace, TraceBank):
            raise ConfigError(f"trace: expected a TraceBank (jaxmec.traces.load), got {type(trace).__name__}")
        if config.frame == "metric":  # the lattice of the largest map, in cells of cell_m
            areas = np.asarray(trace.area if self.maps is None else self.maps.area, np.float64).reshape(-1, 2)
            config = dataclasses.replace(config, lattice_xy=lattice.metric_lattice_xy(areas.tolist(), config.cell_m))
        self.config = config
        """The static configuration (``frame="metric"``: with ``lattice_xy`` derived from the maps)."""
        self.num_slots_m = trace.num_slots
        """``M``, the trace's vehicle slots per frame."""
        self.num_frames = trace.num_frames
        """The trace's frames per seed (one per slot; an episode needs ``episode_slots + 1``)."""
        self.num_trace_seeds = trace.num_seeds
        """``S``, the trace's seeds (independent SUMO runs)."""
        if self.num_frames < config.episode_slots + 1:
            raise ConfigError(
                f"episode_slots: an episode of {config.episode_slots} slots needs "
                f"{config.episode_slots + 1} trace frames; the trace has {self.num_frames}"
            )
        self._trace_shape = (trace.num_seeds, trace.num_frames, trace.num_slots, trace.num_blocks)
        self.num_agents = config.num_uavs
        """``N``, the UAV agents."""
        self.num_actions = config.num_actions
        """``A``, the size of the action set."""
        self.trace = trace
        """The trace bank (several maps: the combined bank)."""

    # ------------------------------------------------------------------ params
    def default_params(self, physical: PhysicalParams | None = None, **overrides: Any) -> EnvParams:
        """Params of this env's trace: the model's defaults, ``physical``, and keyword overrides
        (`PhysicalParams` fields, SI units)."""
        source = self.trace if self.maps is None else self.maps
        return make_params(source, physical, num_altitudes=self.config.num_altitudes, **overrides)

    def check_params(self, params: EnvParams) -> None:
        """Raise ConfigError if ``params`` does not fit this env's static shapes."""
        tr = params.trace
        shape = (tr.num_seeds, tr.num_frames, tr.num_slots, tr.num_blocks)
        if shape != self._trace_shape:
            raise ConfigError(f"params.trace: shape (S, T, M, K) = {shape} differs from the env's {self._trace_shape}")
        maps_p = None if params.maps is None else int(np.shape(params.maps.area)[-2])
        maps_env = None if self.maps is None else self.maps.num_maps
        if maps_p != maps_env:
            desc: dict[int | None, str] = {None: "one map"}
            raise ConfigError(
                f"params.maps: the params are of {desc.get(maps_p, f'{maps_p} maps')}, the env of "
                f"{desc.get(maps_env, f'{maps_env} maps')}"
            )
        if self.config.deployment in CELL_DEPLOYMENTS:
            cells = np.asarray(params.deployment_cells)
            if cells.shape[-2:] != (self.config.num_uavs, 3):
                raise ConfigError(
                    f"params.deployment_cells: deployment={self.config.deployment!r} needs shape "
                    f"[{self.config.num_uavs}, 3], got {list(cells.shape)}"
                )
            hi = np.array(self.config.lattice) - 1
            if cells.size and ((cells < 0) | (cells > hi)).any():
                raise ConfigError(
                    f"params.deployment_cells: cells {cells.tolist()} leave the lattice [0, {hi.tolist()}]"
                )
        if tuple(np.shape(params.altitudes_m))[-1:] != (self.config.num_altitudes,):
            raise ConfigError(
                f"params.altitudes_m: expected {self.config.num_altitudes} levels, got shape "
                f"{np.shape(params.altitudes_m)}"
            )

    # ---------------------------------------------------------------- reset/step
    def reset(self, key: Array, params: EnvParams) -> tuple[Observation, EnvState]:
        """Start an episode: draw a trace seed (several maps: a map uniformly, then one of its seeds),
        a start frame and the initial deployment."""
        k_seed, k_frame, k_dep, k_eval = jax.random.split(key, 4)
        seed = draw_trace_seed(k_seed, params, self.num_trace_seeds)
        frame = jax.random.randint(k_frame, (), 0, self.num_frames - self.config.episode_slots)
        cell = deployment.initial_cells(self.config, k_dep, seed, frame, map_view(params, seed))
        alive = None
        if self.config.fleet_sizes:  # this episode's fleet: agents 0..n-1 fly
            sizes = jnp.asarray(self.config.fleet_sizes, jnp.int32)
            n = jax.random.choice(jax.random.fold_in(k_dep, 1), sizes)
            alive = jnp.arange(self.config.num_uavs) < n
        return self.reset_to(k_eval, cell, seed, frame, params, alive)

    def reset_to(
        self,
        key: Array,
        uav_cell: Array,
        seed: Array,
        frame: Array,
        params: EnvParams,
        alive: Array | None = None,
    ) -> tuple[Observation, EnvState]:
        """Start an episode at a given deployment, trace seed and start frame (evaluation, tests);
        ``alive [N]`` bool: the UAVs that fly (``None``: all)."""
        cfg = self.config
        t0 = jnp.zeros((), jnp.int32)
        params = map_view(params, seed)
        flying = jnp.ones((cfg.num_uavs,), bool) if alive is None else jnp.asarray(alive, bool)
        phys_alive = next_alive = flying if cfg.masks_agents else None
        if cfg.failures != "none":
            key, k_fail = jax.random.split(key)
            next_alive = failures_before(cfg, k_fail, flying, t0 + 1)
        res = physics.simulate_slot(cfg, key, uav_cell, seed, frame, params, phys_alive)
        penalty = jnp.zeros((cfg.raster_size, cfg.raster_size), jnp.float32)
        if cfg.reward == "monitoring":
            penalty, _ = reward.monitoring_update(cfg, penalty, res, params)
        state = EnvState(
            uav_cell=jnp.asarray(uav_cell, jnp.int32),
            trace_seed=jnp.asarray(seed, jnp.int32),
            start_frame=jnp.asarray(frame, jnp.int32),
            t=t0,
            prev_total_mos=res.metrics["total_mos"],
            penalty=penalty,
            alive=flying if next_alive is None else next_alive,
        )
        return observation.observe(cfg, res, state.uav_cell, t0, params, next_alive), state

    def step_cells(self, key: Array, state: EnvState, uav_cell: Array, params: EnvParams) -> StepResult:
        """One slot with the UAVs *placed* at ``uav_cell [N, 3]`` (no movement limit), no automatic reset.

        `step_env` is this after a lattice move; the oracle places UAVs directly.
        """
        cfg = self.config
        t = state.t + 1
        params = map_view(params, state.trace_seed)
        alive = next_alive = None
        if cfg.masks_agents:  # absent UAVs stay where they are
            alive = next_alive = state.alive
            uav_cell = jnp.where(alive[:, None], uav_cell, state.uav_cell)
            if cfg.failures != "none":
                key, k_fail = jax.random.split(key)
                next_alive = failures_before(cfg, k_fail, alive, t + 1)
        res = physics.simulate_slot(cfg, key, uav_cell, state.trace_seed, state.start_frame + t, params, alive)
        team, penalty = reward.slot_reward(cfg, res, state.prev_total_mos, state.penalty, params)
        rew = team
        if cfg.credit == "difference":
            rew = reward.difference_rewards(cfg, res, team, state.prev_total_mos, state.penalty, params)
        new_state = dataclasses.replace(
            state, uav_cell=uav_cell, t=t, prev_total_mos=res.metrics["total_mos"], penalty=penalty
        )
        if alive is not None:
            new_state = dataclasses.replace(new_state, alive=next_alive)
        obs = observation.observe(cfg, res, uav_cell, t, params, next_alive)
        truncated = t >= cfg.episode_slots
        terminated = jnp.zeros((), bool)
        info = {**res.metrics, "team_reward": team.astype(jnp.float32)}
        return obs, new_state, rew.astype(jnp.float32), terminated, truncated, info

    def step_env(self, key: Array, state: EnvState, actions: Array, params: EnvParams) -> StepResult:
        """One slot (``actions [N]`` int32) without the automatic reset."""
        view = map_view(params, state.trace_seed) if self.config.frame == "metric" else None
        return self.step_cells(key, state, lattice.move(self.config, state.uav_cell, actions, view), params)

    def step(self, key: Array, state: EnvState, actions: Array, params: EnvParams) -> StepResult:
        """One slot with automatic reset (gymnax style).

        Args:
          key: PRNG key.
          state: current `EnvState`.
          actions: ``[N]`` int32 action indices.
          params: `EnvParams`.

        Returns:
          ``(obs, state, reward, terminated, truncated, info)``: ``reward`` is the float32 team
          reward (``credit="team"``) or the ``[N]`` difference rewards (``credit="difference"``);
          ``info`` holds the metrics of `METRIC_NAMES` (of the slot just
          played), ``team_reward`` (always the team's) and ``final_obs``.
        """
        k_step, k_reset = jax.random.split(key)
        obs_st, state_st, rew, terminated, truncated, info = self.step_env(k_step, state, actions, params)
        obs_re, state_re = self.reset(k_reset, params)
        done = terminated | truncated
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), state_re, state_st)
        obs = jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), obs_re, obs_st)
        info["final_obs"] = obs_st
        return obs, state, rew, terminated, truncated, info

    def step_batch(
        self, keys: Array, state: EnvState, actions: Array, params: EnvParams, axis_name: str | None = None
    ) -> StepResult:
        """`step` for a batch of ``B`` envs, computing resets only in slots where one ends.

        Same results as ``jax.vmap(env.step, in_axes=(0, 0, 0, None))`` with the same keys, but
        the reset branch sits behind a ``lax.cond`` on "any env done", so synchronised episodes
        (the trainer's case) pay for a reset once per episode instead of every slot.

        Args: ``keys [B, 2]``, ``state`` batched ``[B, ...]``, ``actions [B, N]``;
        ``axis_name``: the name of an enclosing ``vmap`` (e.g. over training seeds). The "any env
        done" predicate is then reduced over it too, so the ``cond`` stays a real branch instead
        of becoming a ``select``.
        """
        split = jax.vmap(jax.random.split)(keys)  # [B, 2, 2]
        k_step, k_reset = split[:, 0], split[:, 1]
        obs_st, state_st, rew, terminated, truncated, info = jax.vmap(self.step_env, in_axes=(0, 0, 0, None))(
            k_step, state, actions, params
        )
        done = terminated | truncated

        def with_reset(_: None) -> tuple[Observation, EnvState]:
            obs_re, state_re = jax.vmap(self.reset, in_axes=(0, None))(k_reset, params)
            pick = lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b)  # noqa: E731
            return jax.tree_util.tree_map(pick, obs_re, obs_st), jax.tree_util.tree_map(pick, state_re, state_st)

        any_done = done.any()
        if axis_name is not None:
            any_done = jax.lax.pmax(any_done.astype(jnp.int32), axis_name) > 0
        obs, state = jax.lax.cond(any_done, with_reset, lambda _: (obs_st, state_st), None)
        info["final_obs"] = obs_st
        return obs, state, rew, terminated, truncated, info


def failures_before(cfg: EnvConfig, key: Array, alive: Array, t: Array) -> Array:
    """``alive [N]`` for slot ``t``: the fleet after the failures that strike before it (`EnvConfig.failures`).

    ``slot:K``: before slot ``K`` one flying UAV, drawn uniformly, fails; ``rate:P``: before every slot each
    flying UAV fails with probability ``P``. The failure is drawn when slot ``t - 1`` ends, so the
    observation the policies act on for slot ``t`` already shows it (the failed UAV's ``action_mask`` row
    is all False).
    """
    kind, value = failure_spec(cfg.failures, cfg.episode_slots)
    if kind == "rate":
        return alive & ~jax.random.bernoulli(key, value, alive.shape)
    pick = jax.random.categorical(key, jnp.where(alive, 0.0, -jnp.inf))
    strikes = (t == int(value)) & alive.any()
    return alive & ~((jnp.arange(alive.shape[0]) == pick) & strikes)


def make_env(
    trace: TraceBank | MapSet, config: EnvConfig | None = None, **param_overrides: Any
) -> tuple[UAVMecEnv, EnvParams]:
    """Convenience: the env and its default params in one call (``trace``: one bank or a MapSet)."""
    env = UAVMecEnv(config or EnvConfig(), trace)
    return env, env.default_params(**param_overrides)
