"""Adapter from the baselines to :class:`jaxmec.algorithms.Algorithm` (for ``jaxmec train --algo ...``).

``make_algorithm(name, env, env_params, total_steps, **config_fields)`` builds the runner's
``Algorithm`` for ``qlearning``, ``om-qlearning``, ``random``, ``static`` or ``greedy``:

* ``num_updates = max(1, total_steps // (num_envs * T))`` iterations (one synchronised
  episode in each of the ``num_envs`` envs per update; ``steps_per_update = num_envs * T``);
* metrics: the baseline's own plus every key of ``jaxmec.ppo.METRIC_NAMES`` it lacks, as ``nan``;
* ``act(policy_params, obs, key)``: the greedy (``act_stochastic``: epsilon-greedy / random)
  policy from the observation alone (the learners decode their lattice cell from
  ``obs.uav_positions_m``). ``greedy`` needs the env state, so its obs-only ``act`` raises;
  evaluate it with ``policies.make_act(env, cfg, env_params)(state, obs, env_state, key, True)``.

``factory(name)`` returns a registry factory ``(train_cfg, env, env_params) -> Algorithm``
reading ``train_cfg.total_steps`` (and, if present, a ``train_cfg.baselines`` mapping of
``name -> {config field: value}``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax.numpy as jnp

from jaxmec.baselines import get
from jaxmec.errors import ConfigError


def make_algorithm(name: str, env: Any, env_params: Any, total_steps: int, **config_fields: Any) -> Any:
    """The :class:`jaxmec.algorithms.Algorithm` of baseline ``name`` (see the module docstring)."""
    from jaxmec.algorithms import Algorithm
    from jaxmec.ppo import METRIC_NAMES as PPO_METRICS

    mod, cfg = get(name, **config_fields)
    steps_per_update = cfg.num_envs * env.config.episode_slots
    n_up = max(1, int(total_steps) // steps_per_update)
    act_full = mod.make_act(env, cfg, env_params)

    def make_chunk(k: int) -> Callable[[Any, Any], tuple[Any, dict[str, Any]]]:
        run = mod.make_update_chunk(env, cfg, k)

        def chunk(state: Any, p: Any) -> tuple[Any, dict[str, Any]]:
            state, m = run(state, p)
            for key in PPO_METRICS:
                if key not in m:
                    m[key] = jnp.full((k,), jnp.nan, jnp.float32)
            return state, m

        return chunk

    def obs_act(deterministic: bool) -> Callable[..., Any]:
        def act(state: Any, obs: Any, key: Any, env_state: Any = None) -> Any:
            if name == "greedy" and env_state is None:
                raise ConfigError("algo: greedy needs the env state; use policies.make_act(...) with env_state")
            return act_full(state, obs, env_state, key, deterministic)

        # jaxmec.evaluate passes the env state to policies that declare they need it.
        act.needs_env_state = name == "greedy"  # type: ignore[attr-defined]
        return act

    fields = {f.name for f in dataclasses.fields(Algorithm)}
    kwargs: dict[str, Any] = dict(
        name=name,
        init=mod.make_init(env, cfg),
        make_chunk=make_chunk,
        act=obs_act(True),
        policy_params=lambda state: state,
        num_updates=n_up,
        steps_per_update=steps_per_update,
        describe={"config": dataclasses.asdict(cfg), "needs_env_state": name == "greedy"},
    )
    if "act_stochastic" in fields:
        kwargs["act_stochastic"] = obs_act(False)
    return Algorithm(**{k: v for k, v in kwargs.items() if k in fields})


def factory(name: str) -> Callable[[Any, Any, Any], Any]:
    """Registry factory ``(train_cfg, env, env_params) -> Algorithm`` for baseline ``name``."""

    def make(train_cfg: Any, env: Any, env_params: Any) -> Any:
        extra = dict(dict(getattr(train_cfg, "baselines", {}) or {}).get(name, {}))
        # ``--envs`` (ppo.num_envs) sets the parallel envs of every algorithm.
        extra.setdefault("num_envs", train_cfg.ppo.num_envs)
        return make_algorithm(name, env, env_params, train_cfg.total_steps, **extra)

    return make


#: Module-level factories for :data:`jaxmec.algorithms.ALGORITHMS` ("module:function" entries).
make_qlearning = factory("qlearning")
make_om_qlearning = factory("om-qlearning")
make_random = factory("random")
make_static = factory("static")
make_greedy = factory("greedy")
