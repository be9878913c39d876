"""What every algorithm is to the rest of jaxmec: one :class:`Algorithm` interface, one policy signature.

An algorithm (a learner such as PPO or tabular Q-learning, or a reference policy run as one)
is a set of pure functions for *one* training seed that the experiment layer wraps in
``jax.jit(jax.vmap(..., axis_name=SEED_AXIS))`` over replicas (seeds, sweep cells):

* ``init(key, env_params) -> state``: everything carried between updates, one pytree
  (checkpointed whole: raw ``uint32[2]`` PRNG keys, an int32 ``update`` counter);
* ``make_chunk(k)(state, env_params) -> (state, metrics)``: ``k`` updates in one
  ``lax.scan``; ``metrics`` maps each of ``metric_names`` to a ``[k]`` array;
* ``policy`` (and optionally ``sampled_policy``): a :data:`~jaxmec.sim.rollout.Policy`,
  ``(policy_params, obs, env_state, env_params, key) -> actions [N]``, fed with
  ``policy_params(state)``. Every learned, reference and baseline policy has this signature,
  so one rollout (:mod:`jaxmec.sim.rollout`) evaluates them all.

The metric schema is the algorithm's: ``metric_names`` starts with :data:`TRAINING_METRICS`
(what every algorithm reports, so that curves compare across methods) followed by its own
(PPO's losses, Q-learning's TD error and epsilon, ...). ``loss_names`` are the metrics the
experiment's divergence guard watches.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import jax
import jax.numpy as jnp

from jaxmec.sim import rollout
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import EPISODE_METRICS

Array = jax.Array

#: ``axis_name`` of the vmap over training replicas (seeds; sweep cells x seeds). A reduction over it may only
#: decide whether a ``lax.cond`` branch runs, never a value: with the seeds sharded over devices the experiment
#: layer runs each device's replicas on their own (``shard_map``), so it reduces over *some* of the replicas.
SEED_AXIS: str = "seed"

#: Metrics every algorithm reports per update: the mean return of the episodes finished in the
#: update, their count, and rollout means of the env's :data:`~jaxmec.sim.types.EPISODE_METRICS`.
TRAINING_METRICS: tuple[str, ...] = ("episode_return", "episodes_finished", *EPISODE_METRICS)

#: Logit given to illegal actions: ``exp(MASK_LOGIT - max)`` underflows to 0 in float32.
MASK_LOGIT: float = -1e9

#: Extra metric of the synchronised-episode algorithms: share of UAV-slots whose cell changed.
MOVE_RATE: str = "move_rate"


#: An algorithm's training state (one seed): PPO's `RunnerState`, Q-learning's `QLearningState`, ...
S = TypeVar("S")


@dataclasses.dataclass(frozen=True)
class Algorithm(Generic[S]):
    """What the experiment needs from an algorithm (all functions are for one seed), over its training state
    type ``S``; see the module doc."""

    name: str
    init: Callable[[Array, EnvParams], S]
    make_chunk: Callable[[int], Callable[[S, EnvParams], tuple[S, dict[str, Array]]]]
    policy: rollout.Policy
    policy_params: Callable[[S], Any]
    num_updates: int
    steps_per_update: int
    metric_names: tuple[str, ...]
    loss_names: tuple[str, ...] = ()
    sampled_policy: rollout.Policy | None = None
    describe: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.metric_names[: len(TRAINING_METRICS)] != TRAINING_METRICS:
            raise ValueError(f"{self.name}: metric_names must start with {TRAINING_METRICS}")
        if not set(self.loss_names) <= set(self.metric_names):
            raise ValueError(f"{self.name}: loss_names must be among metric_names")


def chunk_of(
    iteration: Callable[[Any, EnvParams], tuple[Any, dict[str, Array]]], k: int
) -> Callable[[Any, EnvParams], tuple[Any, dict[str, Array]]]:
    """``k`` calls of ``iteration(state, env_params) -> (state, metrics)`` in one ``lax.scan`` (metrics ``[k]``)."""
    if k < 1:
        raise ValueError(f"chunk: expected a positive number of updates, got {k}")

    def run(state: Any, env_params: EnvParams) -> tuple[Any, dict[str, Array]]:
        return jax.lax.scan(lambda s, _: iteration(s, env_params), state, None, length=k)

    return run


def synchronised_episode(
    env: UAVMecEnv,
    env_params: EnvParams,
    key: Array,
    num_envs: int,
    carry: Any,
    act: rollout.BatchPolicy,
    learn: Callable[[Any, rollout.Step], tuple[Any, dict[str, Array]]] | None = None,
) -> tuple[Any, dict[str, Array]]:
    """One training iteration of the tabular learners and reference policies.

    Resets ``num_envs`` envs and plays one synchronised episode (``T`` slots) in each with
    :func:`jaxmec.sim.rollout.episode_rollout`; ``learn(carry, step) -> (carry, aux scalars)``
    runs after every slot. Returns ``(carry, metrics)``: scalars of :data:`TRAINING_METRICS`
    (``episode_return``: the mean over the ``B`` episodes; ``episodes_finished = B``), ``move_rate``
    and the ``learn`` aux scalars averaged over slots.
    """

    def observe(c: Any, step: rollout.Step) -> tuple[Any, dict[str, Array]]:
        out = {m: jnp.mean(step.info[m]) for m in EPISODE_METRICS}
        out[MOVE_RATE] = jnp.mean((step.next_env_state.uav_cell != step.env_state.uav_cell).any(-1).astype(jnp.float32))
        out["reward"] = step.info["team_reward"]
        if learn is not None:
            c, aux = learn(c, step)
            out.update(aux)
        return c, out

    carry, per_slot = rollout.episode_rollout(env, env_params, key, num_envs, act, carry, observe)
    rewards = per_slot.pop("reward")  # [T, B]
    metrics = {
        "episode_return": jnp.mean(jnp.sum(rewards, axis=0)),
        "episodes_finished": jnp.asarray(num_envs, jnp.float32),
        **{k: jnp.mean(v) for k, v in per_slot.items()},
    }
    return carry, metrics
