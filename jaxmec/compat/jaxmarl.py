"""jaxmec's environment as a JaxMARL ``MultiAgentEnv`` (``pip install 'jaxmec[jaxmarl]'``).

```python
from jaxmec.compat import jaxmarl as jm

env = jm.make("grid10", num_uavs=5, credit="difference")   # any shipped map or bank .npz path
obs, state = env.reset(key)                                 # obs: {"uav_0": [D] float32, ...}
obs, state, rewards, dones, infos = env.step(key, state, {a: 0 for a in env.agents})
avail = env.get_avail_actions(state)                        # {"uav_0": [A] bool, ...}
```

The adapter runs the same jitted `UAVMecEnv` (one env, its
`EnvParams` held by the adapter, since JaxMARL's API has no params
argument), so everything JaxMARL's IPPO / MAPPO scripts do with an env (``jax.vmap`` of
``reset``/``step``, ``LogWrapper``, ``batchify``) works on a jaxmec map unchanged: replace
``jaxmarl.make(NAME, **kwargs)`` by ``jaxmec.compat.jaxmarl.make(SCENARIO, **kwargs)``
(docs/ecosystem.md).

Conventions (JaxMARL's, where jaxmec's differ):

* agents ``uav_0 .. uav_{N-1}``, one ``agent_classes`` group ``"uav"``;
* observations are flat per agent, ``[D] = [L*L*4 + G*G*4 + 6]`` float32: the local window,
  the global map and the vector features of `Observation`, each
  flattened row-major and concatenated (`JaxmecMARLEnv.split_obs` undoes it for a CNN);
* rewards per agent: the team reward for every agent (``credit="team"``, the env's default), or
  each UAV's difference reward (``credit="difference"``, what jaxmec's trainers use);
* ``dones[agent] = dones["__all__"]`` = the episode's truncation after ``episode_slots``;
  ``step`` auto-resets as JaxMARL's base class does (the same key split as
  `UAVMecEnv.step`, so the adapter and the native env agree on the same keys);
* ``infos``: jaxmec's slot metrics and ``team_reward``, each broadcast to ``[N]`` (JaxMARL's
  baselines reshape every info leaf to ``[num_envs * N]``); no ``final_obs``.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec.compat.base import (
    CONFIG_NAMES,
    TRACE_SPLITS,
    flat_observation,
    native_env,
    observation_size,
    split_observation,
)
from jaxmec.sim import lattice
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams, map_view
from jaxmec.sim.types import EnvState
from jaxmec.traces.scenarios import DEFAULT_HELD_OUT_SEEDS
from jaxmec.traces.schema import TraceBank

try:
    from jaxmarl.environments.multi_agent_env import MultiAgentEnv
    from jaxmarl.environments.spaces import Box, Discrete
except ImportError as exc:  # the optional extra is missing: say how to install it
    raise ImportError(
        f"jaxmec.compat.jaxmarl needs the optional package 'jaxmarl' ({exc}); "
        "install it with: pip install 'jaxmec[jaxmarl]'"
    ) from exc

Array = jax.Array

__all__ = ["CONFIG_NAMES", "TRACE_SPLITS", "JaxmecMARLEnv", "JaxmecMARLState", "flat_observation", "make"]


@struct.dataclass
class JaxmecMARLState:
    """The adapter's state: the native env state plus the observation it last returned.

    Attributes:
      env_state: the `EnvState`.
      obs: ``[N, D]`` float32 flat observations of the current slot (`JaxmecMARLEnv.get_obs`).
      done: bool, the episode that led here has just ended (always False after a reset).
      step: int32 slot within the episode (``env_state.t``).
    """

    env_state: EnvState
    obs: Array
    done: Array
    step: Array


class JaxmecMARLEnv(MultiAgentEnv):
    """A JaxMARL ``MultiAgentEnv`` over one `UAVMecEnv` and its params.

    Build it with `make`; see the module docstring for the conventions.
    """

    def __init__(self, env: UAVMecEnv, params: EnvParams, scenario: str = "custom") -> None:
        super().__init__(num_agents=env.num_agents)
        self.env = env
        """The native env."""
        self.params = params
        """The env params every ``reset`` / ``step`` uses."""
        self.scenario = scenario
        """The scenario's name (or ``"custom"`` for a trace bank passed in)."""
        self.agents = [f"uav_{i}" for i in range(env.num_agents)]
        """The agent names ``uav_0 .. uav_{N-1}``."""
        cfg = env.config
        self.local_shape = (cfg.window_size, cfg.window_size, 4)
        """``(L, L, 4)``, the local window's shape inside a flat observation."""
        self.global_shape = (cfg.global_size, cfg.global_size, 4)
        """``(G, G, 4)``, the global map's shape inside a flat observation."""
        self.vector_size = 6
        """The vector features at the end of a flat observation."""
        self.obs_size = observation_size(cfg)
        """``D``, the length of a flat observation."""
        self.observation_spaces = {a: Box(0.0, np.inf, (self.obs_size,), jnp.float32) for a in self.agents}
        """Agent -> ``Box(0, inf, (D,))``."""
        self.action_spaces = {a: Discrete(env.num_actions) for a in self.agents}
        """Agent -> ``Discrete(A)``."""

    # ------------------------------------------------------------------ JaxMARL API
    @partial(jax.jit, static_argnums=(0,))
    def reset(self, key: Array) -> tuple[dict[str, Array], JaxmecMARLState]:
        """A new episode (a trace seed, a start frame and the deployment drawn from ``key``)."""
        obs, env_state = self.env.reset(key, self.params)
        flat = flat_observation(obs)
        state = JaxmecMARLState(env_state=env_state, obs=flat, done=jnp.zeros((), bool), step=env_state.t)
        return self._by_agent(flat), state

    @partial(jax.jit, static_argnums=(0,))
    def step_env(
        self, key: Array, state: JaxmecMARLState, actions: dict[str, Array]
    ) -> tuple[dict[str, Array], JaxmecMARLState, dict[str, Array], dict[str, Array], dict[str, Any]]:
        """One slot without the automatic reset (JaxMARL's ``step`` adds it)."""
        # ``[N]``; JaxMARL's baselines pass each agent's action as ``[]`` or ``[1]``.
        acts = jnp.stack([jnp.asarray(actions[a], jnp.int32).reshape(()) for a in self.agents])
        obs, env_state, reward, terminated, truncated, info = self.env.step_env(key, state.env_state, acts, self.params)
        done = terminated | truncated
        flat = flat_observation(obs)
        n = self.num_agents
        per_agent = jnp.broadcast_to(reward, (n,)).astype(jnp.float32)
        rewards = {a: per_agent[i] for i, a in enumerate(self.agents)}
        dones = {**{a: done for a in self.agents}, "__all__": done}
        infos = {k: jnp.broadcast_to(jnp.asarray(v, jnp.float32), (n,)) for k, v in info.items()}
        new_state = JaxmecMARLState(env_state=env_state, obs=flat, done=done, step=env_state.t)
        return self._by_agent(flat), new_state, rewards, dones, infos

    def get_obs(self, state: JaxmecMARLState) -> dict[str, Array]:  # type: ignore[override]  # JaxMARL types it State
        """The observations of ``state`` (stored in it: a jaxmec observation needs the slot's physics)."""
        return self._by_agent(state.obs)

    @partial(jax.jit, static_argnums=(0,))
    def get_avail_actions(self, state: JaxmecMARLState) -> dict[str, Array]:
        """``{agent: [A] bool}``: False for moves that would leave the lattice (the observation's action mask)."""
        view = map_view(self.params, state.env_state.trace_seed)
        mask = lattice.action_mask(self.env.config, state.env_state.uav_cell, view)
        return {a: mask[i] for i, a in enumerate(self.agents)}

    @property
    def name(self) -> str:
        return f"jaxmec-{self.scenario}"

    @property
    def agent_classes(self) -> dict[str, list[str]]:
        return {"uav": list(self.agents)}

    # ------------------------------------------------------------------ helpers
    def split_obs(self, flat: Array) -> tuple[Array, Array, Array]:
        """``(local [..., L, L, 4], global_map [..., G, G, 4], vector [..., 6])`` of flat observations ``[..., D]``."""
        return split_observation(flat, self.env.config)

    def _by_agent(self, x: Array) -> dict[str, Array]:
        return {a: x[i] for i, a in enumerate(self.agents)}


def make(
    scenario: str | TraceBank = "grid10",
    trace_seeds: str = "train",
    held_out: int = DEFAULT_HELD_OUT_SEEDS,
    **env_kwargs: Any,
) -> JaxmecMARLEnv:
    """A JaxMARL env on a jaxmec map.

    Args:
      scenario: a shipped trace name (``grid10``, ``berlin``), a bank ``.npz`` path, ``synthetic[:SEED]``,
        or a `TraceBank`.
      trace_seeds: ``train`` (the bank without its last ``held_out`` trace seeds: the seeds jaxmec's
        trainer learns on), ``held-out`` (those last seeds: jaxmec's evaluation seeds) or ``all``.
      held_out: how many trace seeds the split holds out (jaxmec's default, ``eval_trace_seeds``).
      env_kwargs: `EnvConfig` fields (``num_uavs``, ``credit``,
        ``episode_slots``, ``observe_others``, ...) and `PhysicalParams`
        fields (``uav_power_w``, ``los_preset``, ...), validated with jaxmec's errors.

    Raises:
      ConfigError: an unknown keyword, a bad value (naming the field) or a bad ``trace_seeds``.
      TraceError: a missing or malformed trace bank.
    """
    env, params, name = native_env(scenario, trace_seeds, held_out, env_kwargs, "jaxmec.compat.jaxmarl.make")
    return JaxmecMARLEnv(env, params, scenario=name)
