"""The one slot loop: ``B`` envs played for ``T`` slots by a batch policy, inside one ``lax.scan``.

Every rollout of jaxmec goes through :func:`play` (and :func:`episode_rollout`, which resets
first): PPO's training rollout, the tabular learners' synchronised training episodes, the
evaluation of every policy (learned, reference, oracle), the sweep's evaluation and the
episode recorded for ``jaxmec render``. What differs between them is passed in:

* ``act(carry, obs, env_state, key) -> (actions [B, N], aux)``: the batch policy (one key for
  the whole batch; :func:`batch_policy` turns a per-env :data:`Policy` into one). With
  ``place=True`` it returns lattice cells ``[B, N, 3]`` instead (the oracle), played with
  :meth:`~jaxmec.sim.env.UAVMecEnv.step_cells`.
* ``observe(carry, step) -> (carry, out)``: what to do with each slot (a :class:`Step`):
  record a transition, update a Q-table, keep metrics or the physics for drawing. The
  ``out`` of every slot is stacked on a leading ``T`` axis.
* ``autoreset``: ``True`` steps with :meth:`~jaxmec.sim.env.UAVMecEnv.step_batch` (episodes
  restart inside the rollout; ``step.info["final_obs"]`` is the finished episode's last
  observation); ``False`` steps without reset (synchronised episodes of exactly ``T`` slots,
  ``step.next_env_state`` the true next state).

Keys: slot ``t`` uses ``k_act[t]`` for the policy and ``split(k_env[t], B)`` for the envs.
:func:`slot_keys` derives both from one key as every episode rollout does.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import EPISODE_METRICS, EnvState, Observation

Array = jax.Array

#: A per-env policy: ``(policy_params, obs [N, ...], env_state, env_params, key) -> actions [N]`` int32.
#: Learned policies read only ``obs``; the greedy heuristic reads the true vehicle positions
#: through ``env_state`` and ``env_params``. Every policy of jaxmec has this signature.
Policy = Callable[[Any, Observation, EnvState, EnvParams, Array], Array]
#: A batch policy: ``(carry, obs [B, ...], env_state [B, ...], key) -> (actions [B, N], aux)``.
BatchPolicy = Callable[[Any, Observation, EnvState, Array], tuple[Array, Any]]


class Step(NamedTuple):
    """One slot of a rollout, as :func:`play`'s ``observe`` sees it (leaves ``[B, ...]``)."""

    obs: Observation  # observation the policy acted on
    env_state: EnvState  # state the policy acted in
    actions: Array  # [B, N] (cells [B, N, 3] with place=True)
    aux: Any  # what the policy returned beside the actions
    reward: Array  # [B] (or [B, N] with per-agent rewards)
    terminated: Array  # [B] bool
    truncated: Array  # [B] bool
    next_obs: Observation  # observation after the slot (after the reset where an episode ended, autoreset=True)
    next_env_state: EnvState  # state after the slot (likewise)
    info: dict[str, Any]  # the slot's metrics [B] (and final_obs with autoreset=True)


def batch_policy(policy: Policy, policy_params: Any, env_params: EnvParams) -> BatchPolicy:
    """A per-env :data:`Policy` as a batch policy: env ``b`` acts with ``split(key, B)[b]``."""

    def act(_: Any, obs: Observation, env_state: EnvState, key: Array) -> tuple[Array, None]:
        b = env_state.t.shape[0]
        keys = jax.random.split(key, b)
        return jax.vmap(policy, in_axes=(None, 0, 0, None, 0))(policy_params, obs, env_state, env_params, keys), None

    return act


def slot_keys(key: Array, num_slots: int) -> tuple[Array, Array]:
    """``(k_act [T, 2], k_env [T, 2])``: slot ``t``'s keys are ``split(split(key, T)[t])``."""
    pairs = jax.vmap(jax.random.split)(jax.random.split(key, num_slots))
    return pairs[:, 0], pairs[:, 1]


def episode_metrics(carry: Any, step: Step) -> tuple[Any, dict[str, Array]]:
    """The default ``observe``: the slot's :data:`~jaxmec.sim.types.EPISODE_METRICS` and team reward, ``[B]`` each."""
    out = {m: step.info[m] for m in EPISODE_METRICS}
    out["reward"] = step.info["team_reward"]
    return carry, out


def play(
    env: UAVMecEnv,
    env_params: EnvParams,
    obs: Observation,
    env_state: EnvState,
    keys: tuple[Array, Array],
    act: BatchPolicy,
    carry: Any = None,
    observe: Callable[[Any, Step], tuple[Any, Any]] = episode_metrics,
    autoreset: bool = False,
    place: bool = False,
    axis_name: str | None = None,
) -> tuple[Any, Observation, EnvState, Any]:
    """Play ``T = len(keys[0])`` slots in ``B`` envs; returns ``(carry, obs, env_state, outs [T, ...])``.

    See the module docstring. ``axis_name``: an enclosing vmap's axis (the trainer's seeds), over
    which :meth:`~jaxmec.sim.env.UAVMecEnv.step_batch` reduces its "any env done" test.
    """
    b = env_state.t.shape[0]
    step_fn: Callable[..., Any]
    if place:
        step_fn = jax.vmap(env.step_cells, in_axes=(0, 0, 0, None))
    elif autoreset:
        step_fn = functools.partial(env.step_batch, axis_name=axis_name)
    else:
        step_fn = jax.vmap(env.step_env, in_axes=(0, 0, 0, None))

    def body(c: tuple, k: tuple[Array, Array]) -> tuple[tuple, Any]:
        carry, obs, es = c
        k_act, k_env = k
        actions, aux = act(carry, obs, es, k_act)
        obs2, es2, reward, term, trunc, info = step_fn(jax.random.split(k_env, b), es, actions, env_params)
        step = Step(obs, es, actions, aux, reward, jnp.asarray(term, bool), jnp.asarray(trunc, bool), obs2, es2, info)
        carry, out = observe(carry, step)
        return (carry, obs2, es2), out

    (carry, obs, env_state), outs = jax.lax.scan(body, (carry, obs, env_state), keys)
    return carry, obs, env_state, outs


def reset_batch(env: UAVMecEnv, env_params: EnvParams, key: Array, num_envs: int) -> tuple[Observation, EnvState]:
    """``(obs, env_state)`` of ``num_envs`` envs reset with ``split(key, num_envs)``."""
    return jax.vmap(env.reset, in_axes=(0, None))(jax.random.split(key, num_envs), env_params)


def episode_rollout(
    env: UAVMecEnv,
    env_params: EnvParams,
    key: Array,
    num_envs: int,
    act: BatchPolicy,
    carry: Any = None,
    observe: Callable[[Any, Step], tuple[Any, Any]] = episode_metrics,
    place: bool = False,
    num_slots: int | None = None,
) -> tuple[Any, Any]:
    """Reset ``num_envs`` envs and play one synchronised episode of ``T`` slots in each.

    Keys: ``k_reset, k_run = split(key)``; the envs reset with ``split(k_reset, B)`` and slot
    keys come from :func:`slot_keys` of ``k_run``, so every policy evaluated with the same
    ``key`` plays the same episodes (trace seed, start frame, initial deployment, env noise).
    Returns ``(carry, outs [T, ...])``.
    """
    k_reset, k_run = jax.random.split(key)
    obs, env_state = reset_batch(env, env_params, k_reset, num_envs)
    t = env.config.episode_slots if num_slots is None else num_slots
    carry, _, _, outs = play(
        env, env_params, obs, env_state, slot_keys(k_run, t), act, carry, observe, autoreset=False, place=place
    )
    return carry, outs
