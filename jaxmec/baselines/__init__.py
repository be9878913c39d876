"""Baseline algorithms with the learners' interface (MODEL.md 7): tabular ``qlearning``,
``om-qlearning`` (opponent modelling), the reference policies ``random``, ``static`` and
``greedy``, plus the greedy-sequential ``oracle``, the BS-only floor and the Q-learning
deployment search. See ``docs/baselines.md``.

Every algorithm module exposes, for *one* seed (the caller vmaps over seeds)::

    make_init(env, cfg) -> init(key, env_params) -> state
    make_update_chunk(env, cfg, chunk) -> run(state, env_params) -> (state, metrics)   # metrics: dict of [chunk]
    make_act(env, cfg, env_params=None) -> act(state, obs, env_state, key, deterministic) -> actions [N]

:data:`BASELINES` maps the CLI name to ``(module, config class, config overrides)``.
"""

from __future__ import annotations

import importlib
from typing import Any

from jaxmec.baselines.common import BASE_METRICS

#: CLI name -> (module, config class name, fixed config fields).
BASELINES: dict[str, tuple[str, str, dict[str, Any]]] = {
    "qlearning": ("jaxmec.baselines.qlearning", "QLearningConfig", {}),
    "om-qlearning": ("jaxmec.baselines.om_qlearning", "OMQLearningConfig", {}),
    "random": ("jaxmec.baselines.policies", "PolicyConfig", {"policy": "random"}),
    "static": ("jaxmec.baselines.policies", "PolicyConfig", {"policy": "static"}),
    "greedy": ("jaxmec.baselines.policies", "PolicyConfig", {"policy": "greedy"}),
}


def get(name: str, **config: Any) -> tuple[Any, Any]:
    """``(module, config)`` of baseline ``name``; ``config`` fields override the defaults.

    ``module`` has ``make_init``, ``make_update_chunk``, ``make_act`` and ``METRIC_NAMES``.
    """
    from jaxmec.errors import ConfigError

    if name not in BASELINES:
        raise ConfigError(f"algo: expected one of {', '.join(sorted(BASELINES))}; got {name!r}")
    mod_name, cls_name, fixed = BASELINES[name]
    mod = importlib.import_module(mod_name)
    return mod, getattr(mod, cls_name)(**{**config, **fixed})


__all__ = ["BASELINES", "BASE_METRICS", "get"]
