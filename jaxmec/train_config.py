"""Typed, validated training configuration.

Precedence: dataclass defaults < a TOML file (``--config FILE.toml``, read with
``tomllib``) < command-line flags (``--uavs``, ``--set ppo.lr=1e-3``...).
Every bad value raises :class:`jaxmec.errors.ConfigError` naming the field
(dotted, e.g. ``ppo.num_envs``) and what was expected, before anything is
traced. The resolved configuration is written beside each run's outputs as
``config.json`` (and read back by ``--resume``, ``jaxmec eval`` and
``jaxmec render``).

TOML layout (every key optional)::

    algo = "magcdrl"          # registered algorithm (jaxmec.algorithms)
    scenario = "grid10"       # shipped trace name, a .npz path, or "synthetic"
    num_uavs = 5
    num_seeds = 4
    total_steps = 400_000     # env slots per seed
    [ppo]                     # jaxmec.ppo.PPOConfig
    num_envs = 64
    [network]                 # jaxmec.gat.NetworkConfig
    embed_dim = 32
    [env]                     # jaxmec.env_params.EnvConfig overrides (num_uavs excluded)
    reward = "mos"
    [env_params]              # jaxmec.env_params.make_params keyword overrides
    coverage_radius_m = 300.0
    [baselines.qlearning]     # per-baseline config fields (jaxmec.baselines: QLearningConfig...)
    epsilon = 0.1
    [baselines.deployment]    # the Q-learning deployment search of env.deployment = "qlearning"
    num_iterations = 40       # (DeploymentConfig fields, plus num_frames)

Every table of ``baselines`` is validated against its config class when the config is
loaded (``--set baselines.qlearning.lr=0.05`` works too). ``ppo.num_envs`` (``--envs``)
sets the baselines' parallel envs unless their table gives ``num_envs``.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import types
import typing
from pathlib import Path
from typing import Any, Literal

from jaxmec.errors import ConfigError
from jaxmec.gat import NetworkConfig
from jaxmec.ppo import PPOConfig

#: Env options that training uses unless the config says otherwise: the dense mean-MOS reward
#: learns faster than the paper's sign-of-change reward (docs/training.md); ``env.reward="paper"``
#: restores the paper's Eq. (10).
TRAIN_ENV_DEFAULTS: dict[str, Any] = {"reward": "mos"}


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything that defines a training run (static, hashable except the dicts)."""

    #: Algorithm name (``magcdrl``, ``ac``, ...; see ``jaxmec.algorithms``).
    algo: str = "magcdrl"
    #: Trace: a shipped name (``grid10``, ``berlin``), a ``.npz`` path, or ``synthetic``.
    scenario: str = "grid10"
    #: N, UAVs (agents).
    num_uavs: int = 5
    #: Independent training seeds, trained in parallel (vmapped; on CPU sharded over the host devices
    #: ``jaxmec`` creates, one per core: 4 = 2 per device on 2 cores, see docs/scaling.md).
    num_seeds: int = 4
    #: Training budget in env slots per seed (``num_updates = total_steps // (envs * steps)``).
    total_steps: int = 400_000
    #: Master PRNG seed.
    seed: int = 0
    #: Updates per jitted call (the Python loop's granularity).
    updates_per_chunk: int = 10
    #: Checkpoint every this many updates (a multiple of ``updates_per_chunk``; 0 = at the end only).
    checkpoint_every: int = 100
    #: Checkpoints kept on disk.
    keep_checkpoints: int = 2
    #: Trace seeds held out of training for ``jaxmec eval`` (if the bank has more than this).
    eval_trace_seeds: int = 1
    #: Actor-critic sizes.
    network: NetworkConfig = NetworkConfig()
    #: PPO hyper-parameters.
    ppo: PPOConfig = PPOConfig()
    #: EnvConfig overrides (static env options; ``num_uavs`` comes from the field above).
    #: Training defaults to the dense ``mos`` reward (:data:`TRAIN_ENV_DEFAULTS`, docs/training.md).
    env: dict[str, Any] = dataclasses.field(default_factory=lambda: dict(TRAIN_ENV_DEFAULTS))
    #: ``make_params`` keyword overrides (physical constants, SI units).
    env_params: dict[str, Any] = dataclasses.field(default_factory=dict)
    #: Per-baseline config fields: ``{"qlearning": {"epsilon": 0.05}, "deployment": {...}}``; keys are
    #: baseline names (:data:`jaxmec.baselines.BASELINES`) or ``deployment`` (the Q-learning deployment
    #: search used by ``env.deployment = "qlearning"``).
    baselines: dict[str, Any] = dataclasses.field(default_factory=dict)

    @property
    def num_updates(self) -> int:
        """PPO updates this run performs (per seed)."""
        return max(1, self.total_steps // (self.ppo.num_envs * self.ppo.num_steps))

    @property
    def steps_per_update(self) -> int:
        """Env slots per update per seed."""
        return self.ppo.num_envs * self.ppo.num_steps


#: Inclusive numeric ranges, by dotted field name: (low, high); None = unbounded.
RANGES: dict[str, tuple[float | None, float | None]] = {
    "num_uavs": (1, 64),
    "num_seeds": (1, 1024),
    "total_steps": (1, None),
    "seed": (0, 2**31 - 1),
    "updates_per_chunk": (1, 100_000),
    "checkpoint_every": (0, None),
    "keep_checkpoints": (1, 1000),
    "eval_trace_seeds": (0, 1000),
    "ppo.num_envs": (1, 1 << 20),
    "ppo.num_steps": (1, 1 << 20),
    "ppo.lr": (0.0, 1.0),
    "ppo.update_epochs": (1, 1000),
    "ppo.num_minibatches": (1, 1 << 20),
    "ppo.gamma": (0.0, 1.0),
    "ppo.gae_lambda": (0.0, 1.0),
    "ppo.clip_eps": (0.0, 10.0),
    "ppo.ent_coef": (0.0, None),
    "ppo.vf_coef": (0.0, None),
    "ppo.max_grad_norm": (0.0, None),
    "network.local_features": (1, 4096),
    "network.global_features": (1, 4096),
    "network.local_stride": (1, 11),
    "network.embed_dim": (1, 4096),
    "network.gat_heads": (1, 64),
    "network.gat_head_dim": (1, 4096),
    "network.comm_range_m": (0.0, None),
    "network.agent_id_bits": (0, 16),
}


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(name: str, value: Any, tp: Any) -> Any:
    """Check ``value`` against the annotation ``tp``; return it (tuples from lists)."""
    origin = typing.get_origin(tp)
    if tp is Any:
        return value
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            raise ConfigError(f"{name}: expected one of {', '.join(map(repr, choices))}; got {value!r}")
        return value
    if origin in (typing.Union, types.UnionType):
        for arg in typing.get_args(tp):
            try:
                return _coerce(name, value, arg)
            except ConfigError:
                continue
        raise ConfigError(f"{name}: expected {_type_name(tp)}, got {value!r}")
    if tp is type(None):
        if value is not None:
            raise ConfigError(f"{name}: expected nothing, got {value!r}")
        return None
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true/false, got {value!r} ({type(value).__name__})")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{name}: expected a number, got {value!r} ({type(value).__name__})")
        if not math.isfinite(float(value)):
            raise ConfigError(f"{name}: expected a finite number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r} ({type(value).__name__})")
        return value
    if origin is tuple:
        args = typing.get_args(tp)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{name}: expected a list, got {value!r} ({type(value).__name__})")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{name}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{name}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(f"{name}[{i}]", v, a) for i, (v, a) in enumerate(zip(value, args, strict=True)))
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{name}: expected a table, got {value!r} ({type(value).__name__})")
        return dict(value)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, name)
    raise ConfigError(f"{name}: unsupported type {_type_name(tp)}")  # pragma: no cover


def _build(cls: type, data: Any, prefix: str = "") -> Any:
    """Construct dataclass ``cls`` from a (partial) dict, validating every key."""
    if dataclasses.is_dataclass(data) and isinstance(data, cls):
        return data
    where = prefix or "config"
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"{prefix + '.' if prefix else ''}{unknown[0]}: unknown key "
            f"(known keys of {where}: {', '.join(sorted(fields))})"
        )
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        name = f"{prefix}.{key}" if prefix else key
        v = _coerce(name, value, hints[key])
        lo, hi = RANGES.get(name, (None, None))
        if isinstance(v, int | float) and not isinstance(v, bool):
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
                raise ConfigError(f"{name}: expected a value in {rng}, got {v}")
        if isinstance(v, tuple) and (name.endswith("_channels") or name.endswith("head_hidden")):
            if any(int(c) < 1 for c in v):
                raise ConfigError(f"{name}: expected positive sizes, got {list(v)}")
        kwargs[key] = v
    return cls(**kwargs)


def _check_cross(cfg: TrainConfig) -> None:
    """Constraints between fields."""
    if cfg.ppo.num_envs % cfg.ppo.num_minibatches:
        raise ConfigError(
            f"ppo.num_minibatches: must divide ppo.num_envs ({cfg.ppo.num_envs}), "
            f"got {cfg.ppo.num_minibatches}"
        )
    if cfg.checkpoint_every and cfg.checkpoint_every % cfg.updates_per_chunk:
        raise ConfigError(
            f"checkpoint_every: must be a multiple of updates_per_chunk ({cfg.updates_per_chunk}), "
            f"got {cfg.checkpoint_every}"
        )
    if "num_uavs" in cfg.env:
        raise ConfigError("env.num_uavs: set the top-level num_uavs (--uavs) instead")
    if not cfg.algo or not cfg.scenario:
        raise ConfigError("algo/scenario: must not be empty")
    _check_baselines(cfg.baselines)


def _check_baselines(table: dict[str, Any]) -> None:
    """Validate ``baselines.<name>`` tables against their config classes (errors name the field)."""
    from jaxmec import baselines as bl

    known = sorted([*bl.BASELINES, "deployment"])
    for name, fields in table.items():
        if name not in known:
            raise ConfigError(f"baselines.{name}: unknown baseline (expected some of {', '.join(known)})")
        if not isinstance(fields, dict):
            raise ConfigError(f"baselines.{name}: expected a table of config fields, got {fields!r}")
        fields = dict(fields)
        if name == "deployment":
            from jaxmec.baselines.deployment import DeploymentConfig as cls

            n = fields.pop("num_frames", 8)
            if isinstance(n, bool) or not isinstance(n, int) or n < 1:
                raise ConfigError(f"baselines.deployment.num_frames: expected a positive integer, got {n!r}")
        else:
            mod_name, cls_name, fixed = bl.BASELINES[name]
            clash = sorted(set(fields) & set(fixed))
            if clash:
                raise ConfigError(f"baselines.{name}.{clash[0]}: fixed for this baseline ({fixed[clash[0]]!r})")
            import importlib

            cls = getattr(importlib.import_module(mod_name), cls_name)
            fields = {**fields, **fixed}
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(fields) - names)
        if unknown:
            raise ConfigError(
                f"baselines.{name}.{unknown[0]}: unknown key (known keys: {', '.join(sorted(names))})"
            )
        try:
            cls(**fields)
        except ConfigError as exc:
            raise ConfigError(f"baselines.{name}.{exc}") from exc
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"baselines.{name}: {exc}") from exc


def from_dict(data: dict[str, Any]) -> TrainConfig:
    """Validated :class:`TrainConfig` from a (partial) nested dict."""
    data = merge({"env": dict(TRAIN_ENV_DEFAULTS)}, data)
    cfg = _build(TrainConfig, data)
    _check_cross(cfg)
    return cfg


def to_dict(cfg: TrainConfig) -> dict[str, Any]:
    """Plain nested dict (tuples as lists), the inverse of :func:`from_dict`."""

    def conv(x: Any) -> Any:
        if isinstance(x, tuple | list):
            return [conv(v) for v in x]
        if isinstance(x, dict):
            return {k: conv(v) for k, v in x.items()}
        return x

    return conv(dataclasses.asdict(cfg))


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dict (ConfigError naming the file on failure)."""
    p = Path(path)
    try:
        with p.open("rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: config file not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: not UTF-8 text ({exc.reason} at byte {exc.start})") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read the config file: {exc.strerror or exc}") from exc


def merge(base: dict[str, Any], over: dict[str, Any]) -> dict[str, Any]:
    """Recursive dict merge, ``over`` wins."""
    out = dict(base)
    for k, v in over.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = merge(out[k], v)
        else:
            out[k] = v
    return out


def nest_dotted(key: str, value: Any, into: dict[str, Any] | None = None) -> dict[str, Any]:
    """Set ``into["a"]["b"]["c"] = value`` for ``key = "a.b.c"`` (creating tables); returns ``into``.

    Raises ConfigError if a part of the path is already a value, not a table.
    """
    out: dict[str, Any] = {} if into is None else into
    node = out
    parts = key.split(".")
    for part in parts[:-1]:
        node = node.setdefault(part, {})
        if not isinstance(node, dict):
            raise ConfigError(f"{key}: {part} is not a table")
    node[parts[-1]] = value
    return out


def parse_set(items: list[str]) -> dict[str, Any]:
    """``["ppo.lr=1e-3", "env.reward='mos'"]`` -> nested dict; values parsed as TOML.

    A value that is not valid TOML is taken as a bare string (``env.reward=mos``).
    """
    out: dict[str, Any] = {}
    for item in items:
        if "=" not in item:
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE (e.g. ppo.lr=1e-3)")
        key, raw = item.split("=", 1)
        key = key.strip()
        if not key:
            raise ConfigError(f"--set {item!r}: empty key")
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        try:
            nest_dotted(key, value, out)
        except ConfigError as exc:
            raise ConfigError(f"--set {item!r}: {exc}") from exc
    return out


def save_json(cfg: TrainConfig, path: str | Path) -> None:
    """Write the resolved config as JSON, atomically."""
    from jaxmec.runner import atomic_write_text

    atomic_write_text(Path(path), json.dumps(to_dict(cfg), indent=2, sort_keys=True) + "\n")


def load_json(path: str | Path) -> TrainConfig:
    """Read a run's ``config.json`` back."""
    p = Path(path)
    try:
        data = json.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: not found (is this a jaxmec run directory?)") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: invalid JSON: {exc}") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a JSON object (a jaxmec run's config), got {type(data).__name__}")
    try:
        return from_dict(data)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc
