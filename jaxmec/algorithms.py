"""The algorithm registry: ``name -> factory``, shared by the CLI, runner, eval and render.

A factory takes ``(cfg: TrainConfig, env, env_params)`` and returns an
:class:`Algorithm`: pure functions for *one* seed that the runner wraps in
``jax.jit(jax.vmap(..., axis_name=SEED_AXIS))``. Everything an algorithm
carries between updates is one pytree ``state`` (checkpointed whole: use raw
``uint32[2]`` PRNG keys and a scalar int32 ``update`` counter). Its per-update
metrics are a dict of scalars with at least the keys of
:data:`jaxmec.ppo.METRIC_NAMES` (``nan`` where not applicable).

To add an algorithm (``qlearning``, ``random``, ...)::

    from jaxmec.algorithms import Algorithm, register
    register("qlearning", make_qlearning)   # make_qlearning(cfg, env, env_params) -> Algorithm

Built-ins: ``magcdrl`` (CNN + GAT actor-critic, PPO), ``ac`` (the same
without the GAT), and the baselines of :mod:`jaxmec.baselines`: ``qlearning``,
``om-qlearning``, ``random``, ``static``, ``greedy``.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Callable
from typing import Any

#: ``axis_name`` of the vmap over seeds.
SEED_AXIS: str = "seed"

#: Metrics every algorithm reports per update: the mean return of the episodes finished in
#: the update, their count, and rollout means of the env's info metrics.
SHARED_METRICS: tuple[str, ...] = (
    "episode_return",
    "episodes_finished",
    "mean_mos",
    "offloading_rate",
    "uavs_offloading",
    "outage_share",
)


@dataclasses.dataclass(frozen=True)
class Algorithm:
    """What the runner needs from an algorithm (all functions are for one seed).

    Attributes:
      name: registry name.
      init: ``(key, env_params) -> state``.
      make_chunk: ``K -> ((state, env_params) -> (state, metrics))``; metrics
        leaves ``[K]``. The chunk may use collectives over :data:`SEED_AXIS`.
      act: ``(policy_params, obs, key) -> actions [N]`` greedy evaluation
        policy for one env's observation (``key`` for stochastic policies).
      policy_params: ``state -> policy_params``.
      num_updates: updates in the whole run.
      steps_per_update: env slots per update (per seed).
      describe: a dict of facts for logs/docs (parameter count...).
    """

    name: str
    init: Callable[[Any, Any], Any]
    make_chunk: Callable[[int], Callable[[Any, Any], tuple[Any, dict[str, Any]]]]
    act: Callable[[Any, Any, Any], Any]
    policy_params: Callable[[Any], Any]
    num_updates: int
    steps_per_update: int
    describe: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: Optional ``(policy_params, obs, key) -> actions [N]`` sampling from the learned
    #: (stochastic) policy; ``jaxmec eval`` reports it as ``trained_sampled``.
    act_stochastic: Callable[[Any, Any, Any], Any] | None = None


AlgoFactory = Callable[[Any, Any, Any], Algorithm]

#: name -> factory (or "module:function" string, imported on first use).
ALGORITHMS: dict[str, AlgoFactory | str] = {
    "magcdrl": "jaxmec.ppo:make_magcdrl",
    "ac": "jaxmec.ppo:make_ac",
    "qlearning": "jaxmec.baselines.registry:make_qlearning",
    "om-qlearning": "jaxmec.baselines.registry:make_om_qlearning",
    "random": "jaxmec.baselines.registry:make_random",
    "static": "jaxmec.baselines.registry:make_static",
    "greedy": "jaxmec.baselines.registry:make_greedy",
}


def register(name: str, factory: AlgoFactory | str) -> None:
    """Add (or replace) an algorithm."""
    ALGORITHMS[name] = factory


def names() -> list[str]:
    """Registered algorithm names."""
    return sorted(ALGORITHMS)


def get(name: str) -> AlgoFactory:
    """The factory of ``name`` (ConfigError listing the choices if unknown)."""
    from jaxmec.errors import ConfigError

    if name not in ALGORITHMS:
        raise ConfigError(f"algo: expected one of {', '.join(names())}; got {name!r}")
    f = ALGORITHMS[name]
    if isinstance(f, str):
        mod, fn = f.split(":")
        f = getattr(importlib.import_module(mod), fn)
        ALGORITHMS[name] = f
    return f
