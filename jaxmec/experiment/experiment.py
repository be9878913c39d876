"""One :class:`Experiment`, built once per configuration: the scenario, the env, its params, the algorithm.

Every command that trains or reads a run builds its ``Experiment`` the same way
(:meth:`Experiment.build`):

1. the scenario's trace bank is loaded and split into training and held-out trace seeds
   (:func:`jaxmec.traces.scenarios.split_trace`); a scenario of several maps (``grid10,berlin``)
   is loaded as one :class:`~jaxmec.traces.multimap.MapSet` and split per map
   (:func:`jaxmec.traces.multimap.split_maps`: every map keeps its last seeds for evaluation);
2. the env (:class:`~jaxmec.sim.env.UAVMecEnv` over the training seeds) and its
   :class:`~jaxmec.sim.params.EnvParams` are made from ``cfg.env`` / ``cfg.env_params``; with
   ``env.deployment = "qlearning"`` the Q-learning deployment search fills the cells (once per
   process; the cells are written into the resolved config, so eval, render and resume reuse them);
3. the algorithm is built from the registry with the config tables it declares;
4. the training state's shapes (``abstract_state``: every seed, leading axis ``num_seeds``)
   are traced, not compiled.

Model-building errors (a network that does not fit the observation, ...) become
:class:`~jaxmec.errors.ConfigError` naming the algorithm, before anything is written.
"""

from __future__ import annotations

import dataclasses
import functools
import json
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from jaxmec.agents import registry
from jaxmec.agents.base import Algorithm
from jaxmec.agents.deployment_search import fill_deployment_cells
from jaxmec.errors import ConfigError, JaxmecError, first_line
from jaxmec.experiment.config import TrainConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams
from jaxmec.traces.multimap import MapSet, held_out_map_seeds, load_maps, split_maps
from jaxmec.traces.scenarios import held_out_seeds, load_scenario, scenario_names, split_trace
from jaxmec.traces.schema import TraceBank

#: Process-wide cache of Q-learning deployment cells (``train`` and ``eval`` of one run share them).
_DEPLOYMENT_CACHE: dict[str, np.ndarray] = {}


def load_trace(scenario: str) -> TraceBank | MapSet:
    """The scenario's trace: one :class:`TraceBank`, or a :class:`MapSet` when it names several maps."""
    return load_scenario(scenario) if len(scenario_names(scenario)) == 1 else load_maps(scenario)


def split_for_training(bank: TraceBank | MapSet, held_out: int) -> tuple[TraceBank | MapSet, TraceBank | MapSet]:
    """``(train, eval)``: :func:`~jaxmec.traces.scenarios.split_trace`, or per map for a MapSet."""
    return split_maps(bank, held_out) if isinstance(bank, MapSet) else split_trace(bank, held_out)


def make_env(cfg: TrainConfig, bank: TraceBank | MapSet) -> tuple[UAVMecEnv, EnvParams]:
    """``(env, params)`` of ``cfg`` over ``bank`` (one bank or a MapSet; ConfigError naming the
    ``env.`` / ``env_params.`` field on bad input)."""
    try:
        env = UAVMecEnv(cfg.env, bank)
    except ConfigError as exc:
        if not isinstance(bank, MapSet):
            raise
        raise ConfigError(f"env.{exc}") from exc
    try:
        params = env.default_params(cfg.env_params)
    except ConfigError as exc:
        raise ConfigError(f"env_params.{exc}") from exc
    if cfg.env.deployment in ("fixed", "qlearning") and cfg.env_params.deployment_cells is not None:
        env.check_params(params)
    return env, params


def qlearning_cells(cfg: TrainConfig, train_bank: TraceBank | MapSet) -> np.ndarray:
    """``[N, 3]`` cells of ``deployment="qlearning"``, searched on the *training* trace seeds.

    Deterministic in ``cfg.seed``; settings from ``cfg.baselines.deployment``. Cached per process.
    """
    key = json.dumps(
        [
            cfg.scenario,
            dataclasses.asdict(cfg.env),
            dataclasses.asdict(cfg.env_params),
            cfg.seed,
            dataclasses.asdict(cfg.baselines.deployment),
            cfg.eval_trace_seeds,
        ],
        sort_keys=True,
        default=str,
    )
    if key not in _DEPLOYMENT_CACHE:
        env, params = make_env(cfg, train_bank)
        k = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 0xDE9)
        _, result = fill_deployment_cells(env, params, k, cfg.baselines.deployment)
        _DEPLOYMENT_CACHE[key] = np.asarray(result.cells)
    return _DEPLOYMENT_CACHE[key]


def resolve_deployment(cfg: TrainConfig, train_bank: TraceBank | MapSet) -> TrainConfig:
    """``cfg`` with ``env_params.deployment_cells`` searched when ``env.deployment = "qlearning"`` needs them."""
    if cfg.env.deployment != "qlearning" or cfg.env_params.deployment_cells is not None:
        return cfg
    cells = tuple((int(row[0]), int(row[1]), int(row[2])) for row in qlearning_cells(cfg, train_bank))
    return dataclasses.replace(cfg, env_params=dataclasses.replace(cfg.env_params, deployment_cells=cells))


def build_algorithm(cfg: TrainConfig, env: UAVMecEnv, params: EnvParams) -> Algorithm:
    """The registered algorithm of ``cfg.algo`` with the config tables it declares."""
    spec = registry.get(cfg.algo)
    try:
        return spec.build(env, params, cfg.total_steps, *(cfg.table(t) for t in spec.tables))
    except JaxmecError:
        raise
    except Exception as exc:  # noqa: BLE001 - e.g. a network that does not fit the obs shapes
        raise ConfigError(
            f"algo {cfg.algo!r}: cannot build the model for this configuration (check network.* "
            f"and env.*): {first_line(exc)}"
        ) from exc


@dataclasses.dataclass(frozen=True)
class Experiment:
    """A configuration made concrete (see the module docstring). Build with :meth:`build`."""

    cfg: TrainConfig
    bank: TraceBank
    env: UAVMecEnv
    env_params: EnvParams
    algo: Algorithm
    abstract_state: Any
    #: The scenario's maps when it names several (``bank`` is then their combined bank), else None.
    maps: MapSet | None = None

    @classmethod
    def build(cls, cfg: TrainConfig, bank: TraceBank | MapSet | None = None) -> Experiment:
        """Everything of ``cfg`` but the compiled programs (``bank``: the scenario's, if already loaded;
        a :class:`~jaxmec.traces.multimap.MapSet` for several maps)."""
        bank = bank if bank is not None else load_trace(cfg.scenario)
        train_bank, _ = split_for_training(bank, cfg.eval_trace_seeds)
        cfg = resolve_deployment(cfg, train_bank)
        env, params = make_env(cfg, train_bank)
        algo = build_algorithm(cfg, env, params)
        try:
            shapes = jax.eval_shape(lambda p: init_states(cfg, algo, p), params)
        except JaxmecError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise ConfigError(
                f"algo {cfg.algo!r}: cannot build the training state for this configuration (check "
                f"network.*, ppo.* and env.*): {first_line(exc)}"
            ) from exc
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, shapes)
        if isinstance(bank, MapSet):
            return cls(cfg, bank.bank, env, jax.device_put(params), algo, abstract, bank)
        return cls(cfg, bank, env, jax.device_put(params), algo, abstract, None)

    @functools.cached_property
    def eval_env(self) -> tuple[UAVMecEnv, EnvParams]:
        """``(env, params)`` on the held-out trace seeds (the whole bank if it has too few seeds); several
        maps: every map's held-out seeds, combined."""
        return self.eval_env_of(self.cfg)

    def eval_env_of(self, cfg: TrainConfig) -> tuple[UAVMecEnv, EnvParams]:
        """`eval_env` for another config of the same traces (e.g. another fleet: ``jaxmec eval --uavs``)."""
        _, eval_bank = split_for_training(self.bank if self.maps is None else self.maps, self.cfg.eval_trace_seeds)
        env, params = make_env(cfg, eval_bank)
        return env, jax.device_put(params)

    @property
    def held_out_trace_seeds(self) -> int:
        """Trace seeds really held out for evaluation (summed over the maps)."""
        if self.maps is not None:
            return held_out_map_seeds(self.maps, self.cfg.eval_trace_seeds)
        return held_out_seeds(self.bank, self.cfg.eval_trace_seeds)

    def init_state(self, out_shardings: Any = None) -> Any:
        """The initial training state of every seed (leading axis ``num_seeds``)."""
        return init_states(self.cfg, self.algo, self.env_params, out_shardings)

    def init_program(self, out_shardings: Any = None) -> tuple[Any, tuple]:
        """:func:`init_program` of this experiment: ``(jitted function, arguments)``."""
        return init_program(self.cfg, self.algo, self.env_params, out_shardings)


def init_program(
    cfg: TrainConfig, algo: Algorithm, env_params: EnvParams, out_shardings: Any = None
) -> tuple[Any, tuple]:
    """``(jitted function, its arguments)`` whose call gives the initial states of all seeds (see
    :func:`init_states`); split so that ``jaxmec train`` can compile it beside its first chunk."""

    def init_all(p: Any) -> Any:
        ks = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
        return jax.vmap(algo.init, in_axes=(0, None))(ks, p)

    if out_shardings is not None:
        return jax.jit(init_all, out_shardings=out_shardings), (env_params,)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
    return jax.jit(jax.vmap(algo.init, in_axes=(0, None))), (keys, env_params)


def init_states(cfg: TrainConfig, algo: Algorithm, env_params: EnvParams, out_shardings: Any = None) -> Any:
    """Initial states of all seeds: seed ``s`` starts from ``split(PRNGKey(cfg.seed), num_seeds)[s]``.

    ``out_shardings``: place the state so (:func:`jaxmec.experiment.devices.state_shardings`); the
    keys are then split inside the jitted function (the same keys, no host-local input).
    """
    fn, args = init_program(cfg, algo, env_params, out_shardings)
    return fn(*args)
