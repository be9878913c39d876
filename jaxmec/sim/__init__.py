"""The simulator layer: channel models, the slot physics and the functional environment.

Data flows one way through jaxmec: traces -> **simulator** -> agents -> experiment -> commands.
This package imports only :mod:`jaxmec.traces` (the trace bank it replays) and the base
modules (:mod:`jaxmec.errors`, :mod:`jaxmec.validation`).

Modules (one job each): :mod:`~jaxmec.sim.channel` (pure channel / QoE functions),
:mod:`~jaxmec.sim.config` (static :class:`EnvConfig`, action sets), :mod:`~jaxmec.sim.params`
(:class:`PhysicalParams` -> dynamic :class:`EnvParams`), :mod:`~jaxmec.sim.types`
(observation, state, slot result, metric names), :mod:`~jaxmec.sim.lattice`,
:mod:`~jaxmec.sim.deployment`, :mod:`~jaxmec.sim.physics`, :mod:`~jaxmec.sim.observation`,
:mod:`~jaxmec.sim.reward`, :mod:`~jaxmec.sim.env` (reset / step / step_batch),
:mod:`~jaxmec.sim.rollout` (the one slot loop) and :mod:`~jaxmec.sim.drawing` (one slot drawn
with matplotlib). :mod:`jaxmec.sim.reference` is an
independent NumPy implementation of the same model, the tests' reference.
"""

from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.env import UAVMecEnv, make_env
from jaxmec.sim.params import EnvParams, PhysicalParams, make_params
from jaxmec.sim.types import EPISODE_METRICS, METRIC_NAMES, EnvState, Observation, SlotResult

__all__ = [
    "ACTION_SETS",
    "EPISODE_METRICS",
    "METRIC_NAMES",
    "EnvConfig",
    "EnvParams",
    "EnvState",
    "Observation",
    "PhysicalParams",
    "SlotResult",
    "UAVMecEnv",
    "make_env",
    "make_params",
]
