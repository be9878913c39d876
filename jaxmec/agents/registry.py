"""The one algorithm registry: ``name -> AlgorithmSpec``.

An :class:`AlgorithmSpec` says which configuration tables an algorithm reads (dotted paths
into the experiment's training config, e.g. ``("ppo", "network")`` or
``("baselines.qlearning",)``) and how to build it::

    spec.build(env, env_params, total_steps, *tables) -> Algorithm

The experiment layer resolves the tables and calls ``build``; this layer knows nothing of
the training config itself. To add an algorithm, write its module (``init``, ``make_chunk``,
a :data:`~jaxmec.sim.rollout.Policy`, a metric schema) and :func:`register` a spec.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

from jaxmec.agents import om_qlearning, ppo, qlearning, reference
from jaxmec.agents.base import Algorithm
from jaxmec.agents.network import NetworkConfig
from jaxmec.errors import ConfigError
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams


@dataclasses.dataclass(frozen=True)
class AlgorithmSpec:
    """A registered algorithm.

    Attributes:
      name: the ``--algo`` name.
      tables: dotted paths of the config tables ``build`` takes after ``total_steps``.
      build: ``(env, env_params, total_steps, *tables) -> Algorithm``.
      summary: one line for ``--help`` and the docs.
      learns: whether training changes its policy (reference policies do not).
    """

    name: str
    tables: tuple[str, ...]
    build: Callable[..., Algorithm]
    summary: str
    learns: bool = True


REGISTRY: dict[str, AlgorithmSpec] = {}


def register(spec: AlgorithmSpec) -> None:
    """Add (or replace) an algorithm."""
    REGISTRY[spec.name] = spec


def names() -> list[str]:
    """Registered algorithm names."""
    return sorted(REGISTRY)


def get(name: str) -> AlgorithmSpec:
    """The spec of ``name`` (ConfigError listing the choices if unknown)."""
    if name not in REGISTRY:
        raise ConfigError(f"algo: expected one of {', '.join(names())}; got {name!r}")
    return REGISTRY[name]


def _ppo(use_gat: bool, name: str) -> Callable[..., Algorithm]:
    def build(
        env: UAVMecEnv, env_params: EnvParams, total_steps: int, ppo_cfg: ppo.PPOConfig, net_cfg: NetworkConfig
    ) -> Algorithm:
        return ppo.build(env, env_params, total_steps, ppo_cfg, net_cfg, use_gat, name)

    return build


register(
    AlgorithmSpec(
        "magcdrl",
        ("ppo", "network"),
        _ppo(True, "magcdrl"),
        "M-AGCDRL: CNN + graph-attention actor-critic trained with PPO",
    )
)
register(
    AlgorithmSpec(
        "ac",
        ("ppo", "network"),
        _ppo(False, "ac"),
        "the same actor-critic without the GAT (the paper's ordinary actor-critic), PPO",
    )
)
register(
    AlgorithmSpec(
        "qlearning",
        ("baselines.qlearning",),
        qlearning.build,
        "independent tabular Q-learning on each UAV's lattice cell",
    )
)
register(
    AlgorithmSpec(
        "om-qlearning",
        ("baselines.om_qlearning",),
        om_qlearning.build,
        "opponent-modelling (joint-action) Q-learning, pairwise-factorised",
    )
)
for _name in reference.POLICIES:
    register(
        AlgorithmSpec(
            _name,
            (f"baselines.{_name}",),
            functools.partial(reference.build, name=_name),
            f"the {_name} reference policy (no learning)",
            learns=False,
        )
    )
