"""jaxmec's environment as a PettingZoo ``ParallelEnv`` (``pip install 'jaxmec[pettingzoo]'``).

```python
from jaxmec.compat import pettingzoo as jpz

env = jpz.make("grid10", num_uavs=5, credit="difference", render_mode="rgb_array")
obs, infos = env.reset(seed=0)                       # obs: {"uav_0": [D] float32, ...}
while env.agents:
    actions = {a: env.action_space(a).sample(infos[a]["action_mask"]) for a in env.agents}
    obs, rewards, terminations, truncations, infos = env.step(actions)
frame = env.render()                                 # [H, W, 3] uint8
```

The adapter runs one jitted `UAVMecEnv.reset` and one jitted `UAVMecEnv.step_env` of the native env
on its default device and hands NumPy arrays back, so any library that takes a PettingZoo ``ParallelEnv``
(BenchMARL and TorchRL through ``PettingZooWrapper``, RLlib through ``ParallelPettingZooEnv``, SuperSuit,
a loop of your own) runs on a jaxmec map.

Conventions (PettingZoo's, where jaxmec's differ):

* agents ``uav_0 .. uav_{N-1}``, all of them live for the whole episode;
* observations are flat per agent, ``[D] = [L*L*4 + G*G*4 + 6]`` float32
  (`jaxmec.compat.base.flat_observation`; `jaxmec.compat.base.split_observation` undoes it);
* rewards per agent, Python floats: the team reward for every agent (``credit="team"``, the env's default)
  or each UAV's difference reward (``credit="difference"``);
* no termination; every agent is truncated after ``episode_slots`` slots, and ``agents`` is then empty
  until the next ``reset`` (no automatic reset);
* ``infos[agent]``: ``action_mask`` int8 ``[A]`` (1 for moves that stay on the lattice; gymnasium's
  ``Discrete.sample(mask)`` takes it) and, after a step, jaxmec's slot metrics and ``team_reward`` (floats);
* keys: ``reset(seed=s)`` sets the root key ``PRNGKey(s)`` (without a seed the first reset draws one);
  episode ``e`` since then (0, 1, ...) has the key ``fold_in(root, e)``, split into the reset key and the
  slots' key ``k``; slot ``t`` (0, 1, ...) steps with ``fold_in(k, t)``. The same seed gives the same episodes.
"""

from __future__ import annotations

from collections.abc import Mapping
from numbers import Integral
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.compat.base import flat_observation, native_env, observation_size
from jaxmec.errors import ConfigError
from jaxmec.sim import drawing
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import EnvState
from jaxmec.traces.scenarios import DEFAULT_HELD_OUT_SEEDS
from jaxmec.traces.schema import TraceBank

try:
    from gymnasium import logger, spaces
    from pettingzoo import ParallelEnv
except ImportError as exc:  # the optional extra is missing: say how to install it
    raise ImportError(
        f"jaxmec.compat.pettingzoo needs the optional packages 'pettingzoo' and 'gymnasium' ({exc}); "
        "install them with: pip install 'jaxmec[pettingzoo]'"
    ) from exc

__all__ = ["RENDER_MODES", "JaxmecParallelEnv", "make"]

RENDER_MODES: tuple[str, ...] = ("rgb_array",)
"""``render_mode`` choices besides None: ``rgb_array``, an ``[H, W, 3]`` uint8 frame from ``render()``."""


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode not in RENDER_MODES:
        raise ConfigError(f"render_mode: expected None or one of {', '.join(RENDER_MODES)}, got {render_mode!r}")


def _jitted(env: UAVMecEnv) -> tuple[Any, Any, Any]:
    """The adapter's three programs: reset, step and the frame to draw, each one jitted function."""

    def reset(root: jax.Array, episode: jax.Array, params: EnvParams) -> tuple[Any, ...]:
        k_reset, k_slots = jax.random.split(jax.random.fold_in(root, episode))
        obs, state = env.reset(k_reset, params)
        return flat_observation(obs), obs.action_mask, obs.uav_positions_m, state, k_slots

    def step(k_slots: jax.Array, t: jax.Array, state: EnvState, actions: jax.Array, params: EnvParams) -> Any:
        obs, state, reward, _, truncated, info = env.step_env(jax.random.fold_in(k_slots, t), state, actions, params)
        reward = jnp.broadcast_to(reward, (env.num_agents,))
        return flat_observation(obs), obs.action_mask, obs.uav_positions_m, state, reward, truncated, info

    def frame(state: EnvState, params: EnvParams) -> dict[str, jax.Array]:
        return drawing.slot_frame(env.config, params, state)

    return jax.jit(reset), jax.jit(step), jax.jit(frame)


class JaxmecParallelEnv(ParallelEnv):
    """A PettingZoo ``ParallelEnv`` over one `UAVMecEnv` and its params.

    Build it with `make`; see the module docstring for the conventions.
    """

    metadata: dict[str, Any] = {"render_modes": list(RENDER_MODES), "name": "jaxmec"}

    def __init__(
        self, env: UAVMecEnv, params: EnvParams, scenario: str = "custom", render_mode: str | None = None
    ) -> None:
        _check_render_mode(render_mode)
        self.env = env
        """The native env."""
        self.params = params
        """The env params every ``reset`` / ``step`` uses."""
        self.scenario = scenario
        """The scenario's name (or ``"custom"`` for a trace bank passed in)."""
        self.render_mode = render_mode
        """None or ``"rgb_array"``."""
        self.metadata = {**type(self).metadata, "name": f"jaxmec-{scenario}"}
        self.possible_agents = [f"uav_{i}" for i in range(env.num_agents)]
        """The agent names ``uav_0 .. uav_{N-1}``."""
        self.agents = list(self.possible_agents)
        """The live agents: all of them, or none once the episode has been truncated."""
        d = observation_size(env.config)
        self.observation_spaces = {a: spaces.Box(0.0, np.inf, (d,), np.float32) for a in self.possible_agents}
        """Agent -> ``Box(0, inf, (D,), float32)``."""
        self.action_spaces: dict[str, spaces.Discrete] = {
            a: spaces.Discrete(env.num_actions) for a in self.possible_agents
        }
        """Agent -> ``Discrete(A)``."""
        self._reset_fn, self._step_fn, self._frame_fn = _jitted(env)
        self._root: jax.Array | None = None
        self._episode = 0
        self._state: EnvState | None = None
        self._k_slots: jax.Array | None = None
        self._t = 0
        self._trail: list[np.ndarray] = []

    # ------------------------------------------------------------------ PettingZoo API
    def observation_space(self, agent: str) -> spaces.Box:
        """``Box(0, inf, (D,), float32)``, the flat observation of ``agent``."""
        return self.observation_spaces[self._known(agent)]

    def action_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(A)``, the env's action set."""
        return self.action_spaces[self._known(agent)]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """A new episode: ``(observations, infos)``.

        Args:
          seed: restarts the key sequence (module docstring); None continues it.
          options: ignored (the env has no reset options; PettingZoo's API test passes some).

        Raises:
          ValueError: a ``seed`` that is not an integer.
        """
        if seed is not None:
            if not isinstance(seed, Integral) or isinstance(seed, bool):
                raise ValueError(f"reset: seed: expected an integer or None, got {seed!r}")
            self._root, self._episode = jax.random.PRNGKey(int(seed)), 0
        elif self._root is None:
            self._root, self._episode = jax.random.PRNGKey(int(np.random.default_rng().integers(2**31))), 0
        out = self._reset_fn(self._root, jnp.int32(self._episode), self.params)
        flat, mask, xyz = jax.device_get(out[:3])
        self._state, self._k_slots = out[3], out[4]
        self._episode, self._t, self._trail = self._episode + 1, 0, [xyz]
        self.agents = list(self.possible_agents)
        return self._by_agent(flat), {a: {"action_mask": mask[i].astype(np.int8)} for i, a in enumerate(self.agents)}

    def step(self, actions: Mapping[str, Any]) -> tuple[dict[str, Any], ...]:
        """One slot: ``(observations, rewards, terminations, truncations, infos)``, each keyed by agent.

        Args:
          actions: ``{agent: int}`` for every live agent, each in ``Discrete(A)``.

        Raises:
          RuntimeError: before the first ``reset``, or after the episode has ended (``agents`` is empty).
          ValueError: actions that are not a dict, for unknown or missing agents, or outside ``Discrete(A)``.
        """
        if self._state is None:
            raise RuntimeError("step: call reset() first")
        if not self.agents:
            raise RuntimeError(f"step: the episode ended after {self._t} slots (agents is empty); call reset()")
        acts = self._actions(actions)
        out = self._step_fn(self._k_slots, jnp.int32(self._t), self._state, acts, self.params)
        self._state = out[3]
        flat, mask, xyz, reward, truncated, info = jax.device_get(out[:3] + out[4:])
        self._t += 1
        self._trail.append(xyz)
        agents = list(self.agents)
        metrics = {k: float(v) for k, v in info.items()}
        infos = {a: {"action_mask": mask[i].astype(np.int8), **metrics} for i, a in enumerate(agents)}
        rewards = {a: float(reward[i]) for i, a in enumerate(agents)}
        terminations = dict.fromkeys(agents, False)
        truncations = dict.fromkeys(agents, bool(truncated))
        if truncated:
            self.agents = []
        return self._by_agent(flat), rewards, terminations, truncations, infos

    def render(self) -> np.ndarray | None:
        """``[H, W, 3]`` uint8, the current slot drawn by `jaxmec.sim.drawing` (``render_mode="rgb_array"``).

        Without a ``render_mode`` it warns and returns None, as gymnasium's envs do.

        Raises:
          RuntimeError: before the first ``reset``.
        """
        if self.render_mode is None:
            logger.warn("render: this env was made with render_mode=None; pass render_mode='rgb_array' to make")
            return None
        if self._state is None:
            raise RuntimeError("render: call reset() first")
        frame = jax.device_get(self._frame_fn(self._state, self.params))
        frame.update(drawing.scene(self.env, self.params, int(self._state.trace_seed)))
        return drawing.frame_rgb(frame, self._t, np.stack(self._trail))

    def close(self) -> None:
        """Nothing to release (each frame's figure is dropped once drawn)."""

    # ------------------------------------------------------------------ helpers
    def _known(self, agent: str) -> str:
        if agent not in self.observation_spaces:
            raise ValueError(f"agent: expected one of uav_0 .. uav_{len(self.possible_agents) - 1}, got {agent!r}")
        return agent

    def _actions(self, actions: Mapping[str, Any]) -> np.ndarray:
        """``[N]`` int32 of ``{agent: action}``, checked against the agents and ``Discrete(A)``."""
        if not isinstance(actions, Mapping):
            raise ValueError(f"step: actions: expected a dict {{agent: int}}, got {type(actions).__name__}")
        unknown = [a for a in actions if a not in self.action_spaces]
        missing = [a for a in self.agents if a not in actions]
        if unknown or missing:
            raise ValueError(
                f"step: actions: expected one action for each of {', '.join(self.agents)}; "
                f"unknown agent(s) {unknown}, missing {missing}"
            )
        num_actions = self.env.num_actions
        out = np.empty(len(self.possible_agents), np.int32)
        for i, a in enumerate(self.possible_agents):
            v = np.asarray(actions[a])
            if v.size != 1 or not np.issubdtype(v.dtype, np.integer) or not 0 <= int(v.reshape(())) < num_actions:
                raise ValueError(
                    f"step: actions[{a!r}]: expected an integer in Discrete({num_actions}), 0 .. {num_actions - 1}, "
                    f"got {actions[a]!r}"
                )
            out[i] = int(v.reshape(()))
        return out

    def _by_agent(self, flat: np.ndarray) -> dict[str, np.ndarray]:
        return {a: flat[i] for i, a in enumerate(self.possible_agents)}


def make(
    scenario: str | TraceBank = "grid10",
    trace_seeds: str = "train",
    held_out: int = DEFAULT_HELD_OUT_SEEDS,
    render_mode: str | None = None,
    **env_kwargs: Any,
) -> JaxmecParallelEnv:
    """A PettingZoo ``ParallelEnv`` on a jaxmec map.

    Args:
      scenario: a shipped trace name (``grid10``, ``berlin``), a bank ``.npz`` path, ``synthetic[:SEED]``,
        or a `TraceBank`.
      trace_seeds: ``train`` (the bank without its last ``held_out`` trace seeds: the seeds jaxmec's
        trainer learns on), ``held-out`` (those last seeds: jaxmec's evaluation seeds) or ``all``.
      held_out: how many trace seeds the split holds out (jaxmec's default, ``eval_trace_seeds``).
      render_mode: None, or ``rgb_array`` for ``render()`` frames.
      env_kwargs: `EnvConfig` fields (``num_uavs``, ``credit``, ``episode_slots``, ``observe_others``, ...)
        and `PhysicalParams` fields (``uav_power_w``, ``los_preset``, ...), validated with jaxmec's errors.

    Raises:
      ConfigError: an unknown keyword, a bad value (naming the field), a bad ``trace_seeds`` or ``render_mode``.
      TraceError: a missing or malformed trace bank.
    """
    _check_render_mode(render_mode)  # before the trace bank is loaded
    env, params, name = native_env(scenario, trace_seeds, held_out, env_kwargs, "jaxmec.compat.pettingzoo.make")
    return JaxmecParallelEnv(env, params, scenario=name, render_mode=render_mode)
