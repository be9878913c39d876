"""jaxmec's environment as a batched TorchRL ``EnvBase`` (``pip install 'jaxmec[torchrl]'``).

```python
from jaxmec.compat import torchrl as jt

env = jt.make("grid10", batch_size=64, num_uavs=5, credit="difference")
td = env.reset()                       # td["agents", "observation"]: [64, 5, D] float32
td = env.rand_step(td)                 # uniformly random legal moves (the action spec carries the mask)
data = env.rollout(100, policy)        # a [64, 100] TensorDict, TorchRL's multi-agent layout
```

One `JaxmecTorchRLEnv` is ``B`` envs (``batch_size=[B]``) stepped by ONE jitted function: the native
`UAVMecEnv.step_env` vmapped over the batch, no automatic reset (TorchRL resets done envs itself, through
``"_reset"``, in ``rollout`` and its collectors). Layout (TorchRL's multi-agent convention, one group
``"agents"`` of ``N`` UAVs, as in its VMAS env):

| key | shape | dtype |
|---|---|---|
| ``("agents", "observation")`` | ``[B, N, D]`` | float32: the flat per-agent observation (`flat_observation`) |
| ``("agents", "action_mask")`` | ``[B, N, A]`` | bool: False for moves that would leave the lattice |
| ``("agents", "action")`` | ``[B, N]`` | int64 (int32 accepted): a masked ``Categorical(A)`` spec |
| ``("agents", "reward")`` | ``[B, N, 1]`` | float32: the team reward for every UAV, or its difference reward |
| ``"done"``, ``"terminated"``, ``"truncated"`` | ``[B, 1]`` | bool: truncation after ``episode_slots`` |
| ``("info", name)`` | ``[B]`` | float32: the slot metrics (`METRIC_NAMES`) and ``team_reward``; 0 after a reset |

The done flags sit at the root, shared by the agents (every UAV's episode ends together), as in TorchRL's VMAS
env; a value estimator over per-agent rewards reads them expanded to ``[B, N, 1]`` (BenchMARL does so itself).

The action spec's mask follows the observation's (``update_mask`` at every reset and step), so
``env.rand_action`` and a ``rollout`` without a policy play uniformly random legal moves. A partial reset
follows TorchRL's contract: pass the current TensorDict with ``"_reset"`` set (``step_and_maybe_reset`` does);
the envs not reset keep their state and their entries.

Randomness: the env holds one ``jax.random`` key (``env.set_seed(seed)`` sets it; ``make``'s ``seed``).
Every reset or step splits it, ``key, sub = split(key)``, and env ``b`` of the batch gets ``split(sub, B)[b]``:
a rollout is the native env's on those keys (``tests/test_torchrl.py``).

Tensors cross between JAX and torch through DLPack, without a copy on the CPU: the observations, masks,
rewards, flags and metrics are JAX's output buffers seen as torch tensors, and the actions and the ``"_reset"``
mask cross the other way as they are. Copies remain where a dtype changes (int64 actions are cast to int32 in
torch before they cross; int32 actions cross without one) and where the torch ``device`` is not JAX's. TorchRL's
partial reset writes the reset entries into the input TensorDict in place, so into JAX's buffers of the last
step on the CPU; the env's state stays in JAX and is never handed out.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import jax
import jax.numpy as jnp

from jaxmec.compat.base import CONFIG_NAMES, TRACE_SPLITS, flat_observation, native_env, observation_size
from jaxmec.errors import ConfigError
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import METRIC_NAMES, EnvState
from jaxmec.traces.scenarios import DEFAULT_HELD_OUT_SEEDS
from jaxmec.traces.schema import TraceBank

try:
    import torch
    from tensordict import TensorDict, TensorDictBase
    from torchrl.data import Binary, Categorical, Composite, Unbounded
    from torchrl.envs import EnvBase
except ImportError as exc:  # the optional extra is missing: say how to install it
    raise ImportError(
        f"jaxmec.compat.torchrl needs the optional packages 'torchrl' and 'tensordict' ({exc}); "
        "install it with: pip install 'jaxmec[torchrl]'"
    ) from exc

Array = jax.Array

__all__ = ["CONFIG_NAMES", "INFO_NAMES", "TRACE_SPLITS", "JaxmecTorchRLEnv", "make"]

INFO_NAMES: tuple[str, ...] = (*METRIC_NAMES, "team_reward")
"""The entries of the ``"info"`` group: the slot metrics and the team reward, ``[B]`` float32 each."""
DONE_KEYS: tuple[str, ...] = ("done", "terminated", "truncated")
"""The root done flags, ``[B, 1]`` bool each."""


def check_batch_size(batch_size: Any) -> None:
    """ConfigError unless ``batch_size`` is a positive integer."""
    if not isinstance(batch_size, int) or isinstance(batch_size, bool) or batch_size < 1:
        raise ConfigError(f"batch_size: expected a positive integer (the envs stepped together), got {batch_size!r}")


def _pick(mask: Array, new: Any, old: Any) -> Any:
    """``new`` where ``mask [B]`` is True, else ``old`` (leaf by leaf, the batch on the leading axis)."""
    return jax.tree_util.tree_map(
        lambda a, b: jnp.where(mask.reshape(mask.shape + (1,) * (a.ndim - 1)), a, b), new, old
    )


def _reset_outputs(env: UAVMecEnv, batch: int, key: Array, params: EnvParams) -> tuple[Array, EnvState, dict]:
    """``B`` new episodes: the next key, the batched state and the outputs (metrics 0, flags False)."""
    key, sub = jax.random.split(key)
    obs, state = jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(sub, batch), params)
    out = {
        "observation": flat_observation(obs),
        "action_mask": obs.action_mask,
        **{k: jnp.zeros((batch, 1), bool) for k in DONE_KEYS},
        "info": {k: jnp.zeros((batch,), jnp.float32) for k in INFO_NAMES},
    }
    return key, state, out


def _reset_masked(
    env: UAVMecEnv, batch: int, key: Array, mask: Array, state: EnvState, last: dict, params: EnvParams
) -> tuple[Array, EnvState, dict]:
    """`_reset_outputs` for the envs where ``mask [B]`` is True; the others keep their state and outputs."""
    key, fresh_state, fresh = _reset_outputs(env, batch, key, params)
    return key, _pick(mask, fresh_state, state), _pick(mask, fresh, last)


def _step_outputs(
    env: UAVMecEnv, batch: int, key: Array, state: EnvState, actions: Array, params: EnvParams
) -> tuple[Array, EnvState, dict]:
    """One slot of the ``B`` envs (``actions [B, N]`` int32), no automatic reset; rewards ``[B, N, 1]``."""
    key, sub = jax.random.split(key)
    step = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))
    obs, state, reward, terminated, truncated, info = step(jax.random.split(sub, batch), state, actions, params)
    n = env.num_agents
    out = {
        "observation": flat_observation(obs),
        "action_mask": obs.action_mask,
        "reward": jnp.broadcast_to(reward.reshape(batch, -1), (batch, n))[..., None].astype(jnp.float32),
        "done": (terminated | truncated)[:, None],
        "terminated": terminated[:, None],
        "truncated": truncated[:, None],
        "info": {k: jnp.asarray(info[k], jnp.float32) for k in INFO_NAMES},
    }
    return key, state, out


class JaxmecTorchRLEnv(EnvBase):
    """``B`` jaxmec envs as one TorchRL ``EnvBase`` with ``batch_size=[B]``, stepped by one jitted function.

    Build it with `make`; the module docstring gives the layout, the keys and the copies.

    Args:
      env: the native env.
      params: the env params every reset and step uses.
      batch_size: ``B``, the envs stepped together.
      scenario: the scenario's name (``"custom"`` for a trace bank passed in).
      device: the torch device of the tensors (JAX's outputs cross to it; a copy unless it is JAX's device).
      seed: the seed of the env's ``jax.random`` key.
    """

    def __init__(
        self,
        env: UAVMecEnv,
        params: EnvParams,
        batch_size: int,
        scenario: str = "custom",
        device: str | torch.device = "cpu",
        seed: int = 0,
    ) -> None:
        check_batch_size(batch_size)
        super().__init__(device=device, batch_size=torch.Size([batch_size]))
        self.env = env
        """The native env."""
        self.params = params
        """The env params every reset and step uses."""
        self.scenario = scenario
        """The scenario's name (or ``"custom"`` for a trace bank passed in)."""
        self.agents = [f"uav_{i}" for i in range(env.num_agents)]
        """The agent names ``uav_0 .. uav_{N-1}``, in the order of the ``"agents"`` group's second axis."""
        self.group_map = {"agents": list(self.agents)}
        """TorchRL's group map: the one group ``"agents"`` (what BenchMARL's ``TaskClass.group_map`` returns)."""
        self.obs_size = observation_size(env.config)
        """``D``, the length of a flat observation."""
        self.num_envs = batch_size
        """``B``."""
        self._reset_all = jax.jit(partial(_reset_outputs, env, batch_size))
        self._reset_some = jax.jit(partial(_reset_masked, env, batch_size))
        self._step_all = jax.jit(partial(_step_outputs, env, batch_size))
        jax_device = jax.devices()[0]
        self._jax_torch_device = (
            torch.device("cpu") if jax_device.platform == "cpu" else torch.device("cuda", jax_device.id)
        )
        self._key = jax.random.PRNGKey(seed)
        self._state: EnvState | None = None
        self._last: dict | None = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        b, n, a, d = self.num_envs, self.env.num_agents, self.env.num_actions, self.obs_size
        dev = self.device
        self.observation_spec = Composite(
            agents=Composite(
                observation=Unbounded((b, n, d), dtype=torch.float32, device=dev),
                action_mask=Binary(a, (b, n, a), dtype=torch.bool, device=dev),
                shape=(b, n),
                device=dev,
            ),
            info=Composite(
                {k: Unbounded((b,), dtype=torch.float32, device=dev) for k in INFO_NAMES}, shape=(b,), device=dev
            ),
            shape=(b,),
            device=dev,
        )
        self.action_spec = Composite(
            agents=Composite(action=Categorical(a, (b, n), dtype=torch.int64, device=dev), shape=(b, n), device=dev),
            shape=(b,),
            device=dev,
        )
        self.reward_spec = Composite(
            agents=Composite(reward=Unbounded((b, n, 1), dtype=torch.float32, device=dev), shape=(b, n), device=dev),
            shape=(b,),
            device=dev,
        )
        self.done_spec = Composite(
            {k: Categorical(2, (b, 1), dtype=torch.bool, device=dev) for k in DONE_KEYS}, shape=(b,), device=dev
        )

    # ------------------------------------------------------------------ EnvBase
    def _set_seed(self, seed: int | None) -> None:
        """The env's ``jax.random`` key becomes ``PRNGKey(seed)`` (``None``: 0)."""
        self._key = jax.random.PRNGKey(0 if seed is None else int(seed))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        """New episodes in the envs of ``tensordict["_reset"]`` (all of them without it); the others keep theirs."""
        mask = None if tensordict is None else tensordict.get("_reset", None)
        if mask is not None:
            mask = mask.reshape(self.num_envs)
        if self._state is None or mask is None or bool(mask.all()):
            self._key, self._state, self._last = self._reset_all(self._key, self.params)
        else:
            jmask = self._to_jax(mask.to(torch.bool))
            self._key, self._state, self._last = self._reset_some(
                self._key, jmask, self._state, self._last, self.params
            )
        return self._tensordict(self._last)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        """One slot of every env with ``tensordict["agents", "action"]`` ``[B, N]``; no automatic reset."""
        if self._state is None:
            raise RuntimeError("JaxmecTorchRLEnv: call reset() before step()")
        actions = self._check_actions(tensordict.get(("agents", "action"), None))
        self._key, self._state, out = self._step_all(self._key, self._state, self._to_jax(actions), self.params)
        self._last = {k: v for k, v in out.items() if k != "reward"}
        return self._tensordict(out)

    # ------------------------------------------------------------------ helpers
    def _check_actions(self, actions: torch.Tensor | None) -> torch.Tensor:
        """``[B, N]`` int32 actions (a copy of int64 ones), or ValueError naming the expected shape and dtype."""
        shape = (self.num_envs, self.env.num_agents)
        want = f'("agents", "action"): expected a [{shape[0]}, {shape[1]}] int64 (or int32) tensor of actions in 0..'
        want += f"{self.env.num_actions - 1}"
        if not isinstance(actions, torch.Tensor):
            raise ValueError(f"{want}, got {type(actions).__name__}")
        if tuple(actions.shape) != shape or actions.dtype not in (torch.int64, torch.int32):
            raise ValueError(f"{want}, got shape {list(actions.shape)} and dtype {actions.dtype}")
        if bool(((actions < 0) | (actions >= self.env.num_actions)).any()):
            bad = actions[(actions < 0) | (actions >= self.env.num_actions)]
            raise ValueError(f"{want}, got out-of-range action(s) {sorted(set(bad.tolist()))[:5]}")
        return actions.to(torch.int32)

    def _to_jax(self, tensor: torch.Tensor) -> Array:
        """A torch tensor as a JAX array on JAX's device (zero-copy when the tensor is there already)."""
        return jax.dlpack.from_dlpack(tensor.to(self._jax_torch_device).contiguous())

    def _to_torch(self, array: Array) -> torch.Tensor:
        """A JAX array as a torch tensor on the env's device (zero-copy when it is JAX's device)."""
        return torch.from_dlpack(array).to(self.device)

    def _tensordict(self, out: dict) -> TensorDictBase:
        """The outputs of a reset or a step as a TensorDict in the layout of the specs."""
        b, n = self.num_envs, self.env.num_agents
        agents = {k: self._to_torch(out[k]) for k in ("observation", "action_mask", "reward") if k in out}
        mask = agents["action_mask"]
        self.full_action_spec["agents", "action"].update_mask(mask)
        return TensorDict(
            {
                "agents": TensorDict(agents, batch_size=(b, n), device=self.device),
                "info": TensorDict({k: self._to_torch(v) for k, v in out["info"].items()}, batch_size=(b,)),
                **{k: self._to_torch(out[k]) for k in DONE_KEYS},
            },
            batch_size=(b,),
            device=self.device,
        )


def make(
    scenario: str | TraceBank = "grid10",
    batch_size: int = 64,
    trace_seeds: str = "train",
    held_out: int = DEFAULT_HELD_OUT_SEEDS,
    device: str | torch.device = "cpu",
    seed: int = 0,
    **env_kwargs: Any,
) -> JaxmecTorchRLEnv:
    """A batched TorchRL env of ``batch_size`` envs on a jaxmec map.

    Args:
      scenario: a shipped trace name (``grid10``, ``berlin``), a bank ``.npz`` path, ``synthetic[:SEED]``,
        or a `TraceBank`.
      batch_size: ``B``, the envs stepped together by one jitted call (``env.batch_size == [B]``).
      trace_seeds: ``train`` (the bank without its last ``held_out`` trace seeds: the seeds jaxmec's
        trainer learns on), ``held-out`` (those last seeds: jaxmec's evaluation seeds) or ``all``.
      held_out: how many trace seeds the split holds out (jaxmec's default, ``eval_trace_seeds``).
      device: the torch device of the tensors (``"cpu"``: JAX's buffers, no copy).
      seed: the seed of the env's ``jax.random`` key (``env.set_seed`` sets it again).
      env_kwargs: `EnvConfig` fields (``num_uavs``, ``credit``, ``episode_slots``, ``reward``, ...) and
        `PhysicalParams` fields (``uav_power_w``, ``los_preset``, ...), validated with jaxmec's errors.

    Raises:
      ConfigError: a bad ``batch_size``, an unknown keyword, a bad value (naming the field) or a bad
        ``trace_seeds``.
      TraceError: a missing or malformed trace bank.
    """
    check_batch_size(batch_size)
    env, params, name = native_env(scenario, trace_seeds, held_out, env_kwargs, "jaxmec.compat.torchrl.make")
    return JaxmecTorchRLEnv(env, params, batch_size, scenario=name, device=device, seed=seed)
