"""The typed, validated training configuration (:class:`TrainConfig`).

Precedence: dataclass defaults < a TOML file (``--config FILE.toml``) < command-line flags
(``--uavs``, ``--set ppo.lr=1e-3``...). Every table is a :class:`~jaxmec.validation.Validated`
dataclass of the layer that owns it (``env`` an :class:`~jaxmec.sim.config.EnvConfig`,
``env_params`` a :class:`~jaxmec.sim.params.PhysicalParams`, ``network`` and ``ppo`` the
learner's, ``baselines.*`` the baselines'), so a bad value raises
:class:`~jaxmec.errors.ConfigError` naming the dotted field (``ppo.num_envs: ...``) when the
config is built, before anything is traced. The resolved configuration is written beside each
run as ``config.json`` (read back by ``--resume``, ``jaxmec eval`` and ``jaxmec render``).

TOML layout (every key optional)::

    algo = "magcdrl"          # a registered algorithm (jaxmec.agents.registry)
    scenario = "grid10"       # shipped trace name, a .npz path, or "synthetic"; "grid10,berlin": several maps
    num_seeds = 4
    total_steps = 800_000     # env slots per seed
    [env]                     # jaxmec.sim.config.EnvConfig
    num_uavs = 5
    reward = "mos"
    [env_params]              # jaxmec.sim.params.PhysicalParams (SI units; *_db keys in dB)
    coverage_radius_m = 300.0
    [ppo]                     # jaxmec.agents.ppo.PPOConfig
    num_envs = 64
    [network]                 # jaxmec.agents.network.NetworkConfig
    embed_dim = 32
    [baselines.qlearning]     # jaxmec.agents.qlearning.QLearningConfig (also om_qlearning, random,
    epsilon = 0.1             # static, greedy; num_envs defaults to ppo.num_envs)
    [baselines.deployment]    # the search of env.deployment = "qlearning" (DeploymentConfig)
    num_iterations = 40
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from jaxmec.agents import registry
from jaxmec.agents.deployment_search import DeploymentConfig
from jaxmec.agents.network import NetworkConfig, resolved_network
from jaxmec.agents.om_qlearning import OMQLearningConfig
from jaxmec.agents.ppo import PPOConfig
from jaxmec.agents.qlearning import QLearningConfig
from jaxmec.agents.reference import ReferenceConfig
from jaxmec.errors import ConfigError
from jaxmec.experiment.files import atomic_write_text, read_json
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.params import PhysicalParams
from jaxmec.traces.scenarios import DEFAULT_HELD_OUT_SEEDS, scenario_names
from jaxmec.validation import Validated, from_dict, setting, to_dict


@dataclasses.dataclass(frozen=True)
class BaselinesConfig(Validated):
    """The baselines' tables (``[baselines.<name>]``) and the Q-learning deployment search."""

    qlearning: QLearningConfig = QLearningConfig()
    om_qlearning: OMQLearningConfig = OMQLearningConfig()
    random: ReferenceConfig = ReferenceConfig()
    static: ReferenceConfig = ReferenceConfig()
    greedy: ReferenceConfig = ReferenceConfig()
    #: The Q-learning deployment search used by ``env.deployment = "qlearning"``.
    deployment: DeploymentConfig = DeploymentConfig()


@dataclasses.dataclass(frozen=True)
class TrainConfig(Validated):
    """Everything that defines a training run (static, hashable)."""

    #: Algorithm name (``magcdrl``, ``ac``, ...; see ``jaxmec.agents.registry``).
    algo: str = "magcdrl"
    #: Trace: a shipped name (``grid10``, ``berlin``), a ``.npz`` path, or ``synthetic[:SEED]``; several,
    #: comma-separated (``grid10,berlin``), train one policy across those maps (docs/training.md).
    scenario: str = "grid10"
    #: Independent training seeds, trained in parallel (vmapped; on CPU sharded over the host devices
    #: ``jaxmec`` creates, one per core: 4 = 2 per device on 2 cores, see docs/scaling.md).
    num_seeds: int = setting(4, lo=1, hi=1024)
    #: Training budget in env slots per seed (800k: the knee of the budget curves, docs/training.md).
    total_steps: int = setting(800_000, lo=1)
    #: Master PRNG seed.
    seed: int = setting(0, lo=0, hi=2**31 - 1)
    #: Updates per jitted call (the Python loop's granularity).
    updates_per_chunk: int = setting(10, lo=1, hi=100_000)
    #: Checkpoint every this many updates (a multiple of ``updates_per_chunk``; 0 = at the end only).
    checkpoint_every: int = setting(100, lo=0)
    #: Checkpoints kept on disk.
    keep_checkpoints: int = setting(2, lo=1, hi=1000)
    #: Trace seeds held out of training for ``jaxmec eval`` (if the bank has more than this).
    eval_trace_seeds: int = setting(DEFAULT_HELD_OUT_SEEDS, lo=0, hi=1000)
    #: The environment's static options (N = ``env.num_uavs``). Training defaults to per-agent difference
    #: rewards (``credit="difference"``, docs/training.md), for every algorithm; the env alone defaults to
    #: the team reward. ``--set env.credit=team`` trains on the shared team reward.
    env: EnvConfig = EnvConfig(credit="difference")
    #: The physical constants (SI units).
    env_params: PhysicalParams = PhysicalParams()
    #: Actor-critic sizes (``magcdrl``, ``ac``).
    network: NetworkConfig = NetworkConfig()
    #: PPO hyper-parameters (``magcdrl``, ``ac``); ``ppo.num_envs`` is also every baseline's default.
    ppo: PPOConfig = PPOConfig()
    #: Per-baseline configs and the deployment search.
    baselines: BaselinesConfig = BaselinesConfig()

    def __post_init__(self) -> None:
        super().__post_init__()
        # network.edge_features = "auto" follows what the agents see: fixed here, so config.json states it.
        object.__setattr__(self, "network", resolved_network(self.network, self.env.observe_others))

    def check(self) -> None:
        if self.algo not in registry.REGISTRY:
            raise ConfigError(f"algo: expected one of {', '.join(registry.names())}; got {self.algo!r}")
        if not self.scenario:
            raise ConfigError("scenario: must not be empty")
        try:
            scenario_names(self.scenario)
        except ConfigError as exc:
            raise ConfigError(f"scenario: {exc}") from exc
        if "ppo" in registry.REGISTRY[self.algo].tables:  # only PPO learners split their envs into minibatches
            try:
                self.ppo.check_minibatches()
            except ConfigError as exc:
                raise ConfigError(f"ppo.{exc}") from exc
        if self.env.masks_agents and self.algo in TABULAR_ALGOS:
            what = "env.fleet_sizes" if self.env.fleet_sizes else "env.failures"
            raise ConfigError(
                f"{what}: {self.algo} keeps a Q-table per UAV and cannot train with absent UAVs; "
                "train magcdrl or ac across fleet sizes or with failures"
            )
        if self.checkpoint_every and self.checkpoint_every % self.updates_per_chunk:
            raise ConfigError(
                f"checkpoint_every: must be a multiple of updates_per_chunk ({self.updates_per_chunk}), "
                f"got {self.checkpoint_every}"
            )

    @property
    def num_uavs(self) -> int:
        """N, the number of UAVs (``env.num_uavs``)."""
        return self.env.num_uavs

    def table(self, path: str) -> Any:
        """The config table at dotted ``path`` (``"ppo"``, ``"baselines.qlearning"``), with every
        baseline's ``num_envs`` defaulting to ``ppo.num_envs``."""
        node: Any = self
        for part in path.split("."):
            node = getattr(node, part)
        if getattr(node, "num_envs", 0) is None:
            node = dataclasses.replace(node, num_envs=self.ppo.num_envs)
        return node


#: The tabular learners: one Q-table per UAV, so a fixed fleet (no ``env.fleet_sizes`` / ``env.failures``).
TABULAR_ALGOS: tuple[str, ...] = ("qlearning", "om-qlearning")


def train_config(data: dict[str, Any]) -> TrainConfig:
    """Validated :class:`TrainConfig` from a (partial) nested dict (TOML, JSON, ``--set``)."""
    return from_dict(TrainConfig, data)


def config_dict(cfg: TrainConfig) -> dict[str, Any]:
    """The plain nested dict of ``cfg`` (what ``config.json`` holds); :func:`train_config` inverts it."""
    return to_dict(cfg)


def save_json(cfg: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as JSON, atomically."""
    atomic_write_text(Path(path), json.dumps(config_dict(cfg), indent=2, sort_keys=True) + "\n")


def load_json(path: str | Path) -> TrainConfig:
    """Read a run's ``config.json`` back (ConfigError naming the file and the field on failure)."""
    p = Path(path)
    data = read_json(p, "run directory")
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a JSON object (a jaxmec run's config), got {type(data).__name__}")
    try:
        return train_config(data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
