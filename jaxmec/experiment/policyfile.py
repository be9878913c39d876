"""The exported policy file (``jaxmec export``) and its reader, `load_policy` (``jaxmec.load_policy``).

A policy file is a zip (no pickle anywhere) of two members:

- ``manifest.json``: ``format`` (`FORMAT`), ``format_version`` (`FORMAT_VERSION`), the
  ``jaxmec_version`` that wrote it, ``algo``, ``network`` (the
  `NetworkConfig`, ``use_gat`` included), ``num_agents``, ``num_actions``,
  ``action_set`` (its name and the ``(dx, dy, dh)`` lattice steps of every action, row 0 "stay"),
  ``observation`` (the observation spec: per `Observation` field its shape for the
  ``N`` agents and dtype, the raster channels and vector features, and the `SPEC_ENV_FIELDS` of the
  `EnvConfig` that determine them), ``env`` (the whole EnvConfig), ``env_params``
  (the `PhysicalParams`, SI units), ``training`` (run, scenario, the held-out
  split ``eval_trace_seeds``, training seed, checkpoint update) and ``parameters`` (file, SHA-256, leaves);
- ``params.npz``: one seed's network parameters, one float32 array per leaf, keys ``params/<module>/<name>``.

No optimizer state and no traces. `load_policy` checks everything it reads (a missing or corrupt file,
the format and its version, the env config against the spec, the parameters against the network) and
raises `ConfigError` naming the file and what was expected.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
import zipfile
from collections.abc import Mapping
from importlib.resources import files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import traverse_util

import jaxmec
from jaxmec.agents.network import ActorCritic, NetworkConfig, init_params
from jaxmec.agents.ppo import make_policy
from jaxmec.errors import ConfigError, first_line
from jaxmec.experiment.config import TrainConfig
from jaxmec.sim import rollout
from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.egocentric import METRIC_CHANNELS, METRIC_VECTOR_FEATURES
from jaxmec.sim.params import PhysicalParams
from jaxmec.sim.types import OBS_CHANNELS, VECTOR_FEATURES, Observation
from jaxmec.validation import from_dict

#: ``manifest.json``'s ``format``.
FORMAT: str = "jaxmec-policy"
#: The layout version this jaxmec writes and reads (raised on any incompatible change).
FORMAT_VERSION: int = 1
MANIFEST_NAME: str = "manifest.json"
PARAMS_NAME: str = "params.npz"
#: The Observation fields, in order.
OBSERVATION_FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(Observation))
#: The folder of the shipped policies inside ``jaxmec/experiment/`` (`shipped_policies`).
SHIPPED_POLICY_DIR: str = "policies"
#: The EnvConfig fields that determine the observation's shapes and meaning (the spec's ``env_fields``).
SPEC_ENV_FIELDS: tuple[str, ...] = (
    "num_uavs",
    "lattice_xy",
    "num_altitudes",
    "action_set",
    "raster_size",
    "window_size",
    "global_size",
    "observe_others",
    "episode_slots",
)
#: The `SPEC_ENV_FIELDS` of ``frame="metric"``: the lattice and raster sizes follow each map there (they shape
#: no observation), the cell sizes and the frame do.
METRIC_SPEC_ENV_FIELDS: tuple[str, ...] = (
    *(f for f in SPEC_ENV_FIELDS if f not in ("lattice_xy", "raster_size")),
    "frame",
    "cell_m",
    "raster_per_cell",
    "global_pool",
)
#: Algorithms whose policy reads nothing but the observation (the exportable ones) -> the network's ``use_gat``.
EXPORTABLE_ALGOS: dict[str, bool] = {"magcdrl": True, "ac": False}


def observation_spec(env: EnvConfig) -> dict[str, Any]:
    """The observation spec of ``env``: ``{"fields": {name: {"shape": [N, ...], "dtype": str}}, ...}``.

    Shapes: ``local [N, L, L, 4]``, ``global_map [N, G, G, 4]``, ``vector [N, 6]``, ``action_mask [N, A]``
    (bool), ``uav_positions_m [N, 3]`` (m); they depend on the EnvConfig only, not on the trace bank.
    """
    metric = env.frame == "metric"
    channels = METRIC_CHANNELS if metric else OBS_CHANNELS
    features = METRIC_VECTOR_FEATURES if metric else VECTOR_FEATURES
    n, c = env.num_uavs, len(channels)
    shapes = {
        "local": ([n, env.window_size, env.window_size, c], "float32"),
        "global_map": ([n, env.global_size, env.global_size, c], "float32"),
        "vector": ([n, len(features)], "float32"),
        "action_mask": ([n, env.num_actions], "bool"),
        "uav_positions_m": ([n, 3], "float32"),
    }
    return {
        "fields": {k: {"shape": s, "dtype": d} for k, (s, d) in shapes.items()},
        "channels": list(channels),
        "vector_features": list(features),
        "env_fields": {f: json_value(getattr(env, f)) for f in spec_env_fields(env)},
    }


def spec_env_fields(env: EnvConfig) -> tuple[str, ...]:
    """The EnvConfig fields that determine ``env``'s observation: `SPEC_ENV_FIELDS`, or
    `METRIC_SPEC_ENV_FIELDS` for ``frame="metric"``."""
    return METRIC_SPEC_ENV_FIELDS if env.frame == "metric" else SPEC_ENV_FIELDS


def json_value(x: Any) -> Any:
    """``x`` with tuples as lists (what JSON gives back)."""
    return [json_value(v) for v in x] if isinstance(x, list | tuple) else x


def spec_structs(spec: Mapping[str, Any]) -> Observation:
    """The ``Observation`` of ``jax.ShapeDtypeStruct`` leaves that ``spec`` describes."""
    return Observation(
        **{k: jax.ShapeDtypeStruct(tuple(v["shape"]), np.dtype(v["dtype"])) for k, v in spec["fields"].items()}
    )


def shapes_of(obs: Any) -> dict[str, dict[str, Any]]:
    """``{field: {"shape": [...], "dtype": str}}`` of an Observation (arrays or ShapeDtypeStructs)."""
    return {
        k: {"shape": list(getattr(obs, k).shape), "dtype": np.dtype(getattr(obs, k).dtype).name}
        for k in OBSERVATION_FIELDS
    }


def check_fields_match(
    expected: Mapping[str, Any], got: Mapping[str, Any], what: str, where: str, agents: bool = True
) -> None:
    """ConfigError naming the first Observation field whose shape/dtype in ``got`` differs from ``expected``
    (``agents=False``: the leading agent axis may differ, as the network runs any N)."""

    def key(field: Any) -> Any:
        if agents or not field:
            return field
        return {"shape": list(field["shape"])[1:], "dtype": field["dtype"]}

    for k in OBSERVATION_FIELDS:
        e, g = expected.get(k), got.get(k)
        if key(e) != key(g):
            raise ConfigError(
                f"{where}: observation field {k!r}: the policy expects shape {e and e['shape']} "
                f"{e and e['dtype']}, {what} gives {g and g['shape']} {g and g['dtype']}"
            )


def build_network(net: NetworkConfig, num_actions: int) -> ActorCritic:
    """The actor-critic of an exported policy (``net.use_gat`` says magcdrl or ac)."""
    return ActorCritic(num_actions, net)


def flatten_params(params: Any) -> dict[str, np.ndarray]:
    """``{"params/<module>/<name>": array}`` of a Flax parameter tree (NumPy arrays)."""
    flat = traverse_util.flatten_dict(jax.device_get(params), sep="/")
    return {k: np.asarray(v) for k, v in sorted(flat.items())}


def param_leaves(net: ActorCritic, spec: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """``{key: {"shape", "dtype"}}`` of the parameters ``net`` has for observations of ``spec`` (traced only)."""
    shapes = jax.eval_shape(lambda k, o: init_params(net, k, o), jax.random.PRNGKey(0), spec_structs(spec))
    return {
        k: {"shape": list(v.shape), "dtype": np.dtype(v.dtype).name}
        for k, v in sorted(traverse_util.flatten_dict(shapes, sep="/").items())
    }


def check_param_leaves(expected: Mapping[str, Any], arrays: Mapping[str, np.ndarray], where: str) -> None:
    """ConfigError naming the first parameter that is missing, extra, or of another shape/dtype."""
    missing, extra = sorted(set(expected) - set(arrays)), sorted(set(arrays) - set(expected))
    if missing or extra:
        raise ConfigError(
            f"{where}: the parameters do not fit the network of the manifest: "
            f"missing {missing or 'none'}, unexpected {extra or 'none'}"
        )
    for k, e in expected.items():
        got = {"shape": list(arrays[k].shape), "dtype": arrays[k].dtype.name}
        if got != e:
            raise ConfigError(
                f"{where}: parameter {k!r}: expected shape {e['shape']} {e['dtype']}, got {got['shape']} {got['dtype']}"
            )


def npz_bytes(arrays: Mapping[str, np.ndarray]) -> bytes:
    """``arrays`` as an uncompressed ``.npz`` (no pickle)."""
    buf = io.BytesIO()
    named: dict[str, Any] = dict(arrays)
    np.savez(buf, **named)
    return buf.getvalue()


def shipped_policies() -> list[str]:
    """The names of the policies shipped with the package (``jaxmec/experiment/policies/NAME.policy``)."""
    d = files("jaxmec.experiment") / SHIPPED_POLICY_DIR
    if not d.is_dir():
        return []
    return sorted(f.name.removesuffix(".policy") for f in d.iterdir() if f.name.endswith(".policy"))


def policy_source(path: str | Path) -> Path | Traversable:
    """An existing file, or a shipped policy's name (``general``) to its file in the installed package.

    A bare name (no folder, no such file here) names a shipped policy; ConfigError listing the shipped names
    when neither exists.
    """
    p = Path(path)
    if p.is_file() or p.parent != Path("."):
        return p
    shipped = files("jaxmec.experiment") / SHIPPED_POLICY_DIR / f"{p.name.removesuffix('.policy')}.policy"
    if shipped.is_file():
        return shipped
    if p.suffix == ".policy":
        return p
    raise ConfigError(
        f"{p}: not a policy file here and not a shipped policy name; shipped policies: "
        f"{', '.join(shipped_policies()) or '(none)'} (or a file written by jaxmec export)"
    )


def read_policy_file(path: str | Path) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(manifest, parameter arrays)`` of a policy file (or a shipped policy's name, :func:`policy_source`),
    checked for presence, integrity and format."""
    p = policy_source(path)
    if not p.is_file():
        raise ConfigError(f"{p}: not found or not a file (expected a policy file written by jaxmec export)")
    try:
        with p.open("rb") as fh, zipfile.ZipFile(fh) as zf:
            names = set(zf.namelist())
            for member in (MANIFEST_NAME, PARAMS_NAME):
                if member not in names:
                    raise ConfigError(f"{p}: no {member} inside; not a policy file written by jaxmec export")
            manifest_raw, params_raw = zf.read(MANIFEST_NAME), zf.read(PARAMS_NAME)
    except (zipfile.BadZipFile, OSError, EOFError, ValueError) as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(f"{p}: not a readable policy file (corrupt or not a zip): {exc}") from exc
    try:
        manifest = json.loads(manifest_raw)
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: {MANIFEST_NAME}: invalid JSON: {exc}") from exc
    check_format(manifest, p)
    digest = manifest.get("parameters", {}).get("sha256")
    if digest != hashlib.sha256(params_raw).hexdigest():
        raise ConfigError(f"{p}: {PARAMS_NAME} does not match the SHA-256 in {MANIFEST_NAME} (corrupt file)")
    try:
        with np.load(io.BytesIO(params_raw), allow_pickle=False) as npz:
            arrays = {k: np.asarray(npz[k]) for k in npz.files}
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise ConfigError(f"{p}: {PARAMS_NAME}: unreadable: {exc}") from exc
    return manifest, arrays


def check_format(manifest: Any, where: Path | Traversable) -> None:
    """ConfigError unless ``manifest`` is a jaxmec policy manifest of `FORMAT_VERSION`."""
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        got = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
        raise ConfigError(f"{where}: {MANIFEST_NAME}: expected format {FORMAT!r}, got {got!r}")
    version, writer = manifest.get("format_version"), manifest.get("jaxmec_version", "?")
    if not isinstance(version, int) or isinstance(version, bool):
        raise ConfigError(f"{where}: {MANIFEST_NAME}: format_version: expected an integer, got {version!r}")
    if version != FORMAT_VERSION:
        fix = "upgrade jaxmec to read it" if version > FORMAT_VERSION else "re-export it with this jaxmec"
        raise ConfigError(
            f"{where}: policy format version {version} (written by jaxmec {writer}); this jaxmec "
            f"({jaxmec_version()}) reads format version {FORMAT_VERSION}: {fix}"
        )


def jaxmec_version() -> str:
    """The installed jaxmec's version (the package's ``__version__``)."""
    return str(jaxmec.__version__)


@dataclasses.dataclass(frozen=True, eq=False)
class ExportedPolicy:
    """A policy read by `load_policy`.

    ``act(obs, key=None) -> actions [N] int32`` is jitted; ``policy`` / ``sampled_policy`` are the same
    network as `Policy` functions (fed with ``params``) for the one rollout.
    """

    path: str
    """The policy file it was read from."""
    manifest: dict[str, Any]
    """The file's ``manifest.json`` (see the module docstring: algorithm, network, action set, observation spec,
    env config and params, training provenance)."""
    env_config: EnvConfig
    """The env configuration the policy was trained with."""
    physical: PhysicalParams
    """The physical parameters the policy was trained with."""
    network: ActorCritic
    """The network (its sizes from the manifest)."""
    params: Any
    """The trained network parameters."""

    @property
    def spec(self) -> dict[str, Any]:
        """The observation spec (``manifest["observation"]``)."""
        return self.manifest["observation"]

    @property
    def algo(self) -> str:
        """The algorithm that trained it (``magcdrl`` or ``ac``)."""
        return str(self.manifest["algo"])

    @property
    def num_agents(self) -> int:
        """N, the agents it acts for."""
        return int(self.manifest["num_agents"])

    @property
    def num_actions(self) -> int:
        """A, the size of its action set."""
        return int(self.manifest["num_actions"])

    @property
    def action_moves(self) -> np.ndarray:
        """``[A, 3]`` int32 ``(dx, dy, dh)`` lattice steps of the actions."""
        return np.asarray(self.manifest["action_set"]["moves"], np.int32)

    @functools.cached_property
    def policy(self) -> rollout.Policy:
        """The deterministic (argmax) policy as a rollout `Policy`."""
        return make_policy(self.network, True)

    @functools.cached_property
    def sampled_policy(self) -> rollout.Policy:
        """The sampled policy (as trained) as a rollout `Policy`."""
        return make_policy(self.network, False)

    @functools.cached_property
    def jitted(self) -> tuple[Any, Any]:
        """``(deterministic(params, obs), sampled(params, obs, key))``, jitted."""
        net = self.network
        return (
            jax.jit(lambda p, o: net.decode_obs(p, o, None, True)[2]),
            jax.jit(lambda p, o, k: net.decode_obs(p, o, k, False)[2]),
        )

    def observation(self, obs: Any) -> Observation:
        """``obs`` (an Observation or a dict of its fields; NumPy or JAX) checked against the spec and cast.

        Shapes must equal the spec's ``[N, ...]`` for any number of agents ``N`` (the same in every field, at most
        `max_agents`), optionally after common leading batch axes.
        """
        get = obs.get if isinstance(obs, Mapping) else lambda k: getattr(obs, k, None)
        out, lead = {}, None
        for k in OBSERVATION_FIELDS:
            x = get(k)
            if x is None:
                raise ConfigError(
                    f"obs: missing field {k!r} (expected the Observation fields {', '.join(OBSERVATION_FIELDS)})"
                )
            want = tuple(self.spec["fields"][k]["shape"])[1:]  # after the agent axis
            shape = tuple(np.shape(x))
            here = shape[: len(shape) - len(want)]  # leading axes, the agent axis last
            if len(shape) <= len(want) or shape[len(here) :] != want or (lead is not None and here != lead):
                same = f", with obs.{OBSERVATION_FIELDS[0]}'s leading axes and N: {list(lead)}" if lead else ""
                raise ConfigError(
                    f"obs.{k}: expected shape [..., N, {', '.join(map(str, want))}] (any number of agents N{same}), "
                    f"got {list(shape)}"
                )
            lead = here
            out[k] = jnp.asarray(x, np.dtype(self.spec["fields"][k]["dtype"]))
        if lead is not None and lead[-1] > self.max_agents:
            raise ConfigError(f"obs: N = {lead[-1]} agents; this policy tells at most {self.max_agents} agents apart")
        return Observation(**out)

    @property
    def max_agents(self) -> int:
        """The most agents the policy runs (``2 ** agent_id_bits``; the env's limit of 64 without id bits)."""
        bits = self.network.config.agent_id_bits
        return 2**bits if bits else 64

    def act(self, obs: Any, key: Any = None) -> jax.Array:
        """Actions ``[N]`` int32 (``[..., N]`` for batched obs): argmax with ``key=None``, else sampled with ``key``."""
        o = self.observation(obs)
        det, samp = self.jitted
        if key is None:
            return det(self.params, o)
        if isinstance(key, int):
            key = jax.random.PRNGKey(key)
        return samp(self.params, o, key)

    def train_config(self, scenario: str) -> TrainConfig:
        """A TrainConfig holding this policy's env (``env``, ``env_params``, the held-out split) on ``scenario``."""
        return TrainConfig(
            algo=self.algo,
            scenario=scenario,
            env=self.env_config,
            env_params=self.physical,
            eval_trace_seeds=int(self.manifest["training"]["eval_trace_seeds"]),
        )


def check_manifest(manifest: dict[str, Any], arrays: Mapping[str, np.ndarray], where: Path) -> ExportedPolicy:
    """Check a manifest's fields against each other and the parameters; returns the policy."""
    for key in (
        "algo",
        "network",
        "num_agents",
        "num_actions",
        "action_set",
        "observation",
        "env",
        "env_params",
        "training",
    ):
        if key not in manifest:
            raise ConfigError(f"{where}: {MANIFEST_NAME}: missing key {key!r}")
    for key in ("network", "action_set", "observation", "env", "env_params", "training"):
        if not isinstance(manifest[key], dict):
            raise ConfigError(f"{where}: {MANIFEST_NAME}: {key}: expected an object, got {manifest[key]!r}")
    held_out = manifest["training"].get("eval_trace_seeds")
    if not isinstance(held_out, int) or isinstance(held_out, bool) or held_out < 0:
        raise ConfigError(
            f"{where}: {MANIFEST_NAME}: training.eval_trace_seeds: expected an integer >= 0, got {held_out!r}"
        )
    if manifest["algo"] not in EXPORTABLE_ALGOS:
        raise ConfigError(
            f"{where}: {MANIFEST_NAME}: algo: expected one of {', '.join(EXPORTABLE_ALGOS)}, got {manifest['algo']!r}"
        )
    try:
        env = from_dict(EnvConfig, manifest["env"], "env")
        phys = from_dict(PhysicalParams, manifest["env_params"], "env_params")
        net_cfg = from_dict(NetworkConfig, manifest["network"], "network")
    except ConfigError as exc:
        raise ConfigError(f"{where}: {MANIFEST_NAME}: {exc}") from exc
    spec = observation_spec(env)
    obs = manifest["observation"]
    for f in spec_env_fields(env):
        if obs.get("env_fields", {}).get(f) != spec["env_fields"][f]:
            raise ConfigError(
                f"{where}: {MANIFEST_NAME}: the env config does not match the observation spec: "
                f"env.{f} = {spec['env_fields'][f]!r}, the spec says "
                f"{obs.get('env_fields', {}).get(f)!r}"
            )
    check_fields_match(obs.get("fields", {}), spec["fields"], f"its env config ({MANIFEST_NAME} env)", str(where))
    moves = ACTION_SETS[env.action_set].tolist()
    if manifest["action_set"].get("moves") != moves or manifest["num_actions"] != len(moves):
        raise ConfigError(
            f"{where}: action_set: the moves of {env.action_set!r} differ from this jaxmec's "
            f"{moves} (or num_actions {manifest['num_actions']} != {len(moves)})"
        )
    if manifest["num_agents"] != env.num_uavs:
        raise ConfigError(f"{where}: num_agents: {manifest['num_agents']} differs from env.num_uavs {env.num_uavs}")
    net = build_network(net_cfg, len(moves))
    check_param_leaves(param_leaves(net, spec), arrays, f"{where}: {PARAMS_NAME}")
    params = traverse_util.unflatten_dict({k: jnp.asarray(v) for k, v in arrays.items()}, sep="/")
    return ExportedPolicy(str(where), manifest, env, phys, net, params)


def load_policy(path: str | Path) -> ExportedPolicy:
    """Read and check a policy file written by ``jaxmec export``; see the module docstring.

    Raises ConfigError naming the file and what was expected (missing/corrupt file, another format
    version, an env config that does not match the spec, parameters that do not fit the network).
    """
    manifest, arrays = read_policy_file(path)
    try:
        return check_manifest(manifest, arrays, Path(str(policy_source(path))))
    except ConfigError:
        raise
    except (KeyError, TypeError, AttributeError, ValueError) as exc:  # a hand-edited or damaged manifest
        raise ConfigError(f"{path}: {MANIFEST_NAME}: malformed: {first_line(exc)}") from exc
