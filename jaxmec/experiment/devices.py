"""Training on many devices and hosts: a ``Mesh`` of (seed, env) shards, ``NamedSharding``s, multi-host init.

Design (docs/scaling.md):

* **Mesh.** The devices used (all of ``jax.devices()``, over every process, by default) form a 2-D
  :class:`jax.sharding.Mesh` with axes ``("seed", "env")`` of sizes ``seed_shards x env_shards``.
* **Placement.** Every state leaf has the leading seed axis ``S``; it is sharded over ``"seed"``.
  The env-batch leaves (fields :data:`ENV_BATCH_FIELDS` of the state: ``env_state``, ``obs``,
  ``ep_return``, axis 1 = ``num_envs``) are in addition sharded over ``"env"`` on axis 1. Parameters,
  optimiser state, keys and counters are replicated over ``"env"``. ``env_params`` (trace bank,
  constants) and the chunk's metrics are replicated everywhere.
* **Program.** The training loop's chunk, ``jit(vmap(make_chunk(k), axis_name="seed"))``, is jitted with
  these ``in_shardings``/``out_shardings``; XLA's SPMD partitioner partitions the *global* program.
  It therefore computes exactly what one device computes (same PRNG draws: threefry is
  partitionable, same minibatch blocks over the global env axis), up to float reassociation in the
  cross-device reductions: the PPO loss is a mean over the global minibatch, so the replicated
  parameters receive the all-reduced (averaged) gradient without any change to :mod:`jaxmec.ppo`.
  Seed shards need no communication: with the seeds alone sharded the chunk runs under ``jax.shard_map``
  (:func:`seed_local`), so even the "any env truncated/reset?" ``pmax`` over the seed ``vmap`` stays on each device.
* **Layout choice** (:func:`make_layout`, ``--shard``): ``auto`` puts ``gcd(num_seeds, D)`` devices on
  seeds (no gradient traffic) and the rest on envs when ``num_envs`` divides evenly, else falls back
  to the devices it can use (a note on stderr); on CPU host devices (which share the cores) ``auto``
  shards seeds only, unless ``--devices`` is given or the run is multi-host; ``env``/``seed`` put all
  devices on one axis and raise
  :class:`~jaxmec.errors.ConfigError` if the count does not divide; ``none`` is the 1-device path.
* **Multi-host.** :func:`initialize` wraps :func:`jax.distributed.initialize` (flags or
  ``$JAXMEC_COORDINATOR`` / ``$JAXMEC_NUM_PROCESSES`` / ``$JAXMEC_PROCESS_ID``; CPU collectives via
  gloo). Each process then owns the envs (or seeds) of its devices; process 0 alone writes
  ``config.json``, ``run.json`` and the metrics files; every process takes part in orbax's
  checkpoint saves and restores of the sharded state (a shared run directory).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import sys
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.experimental import multihost_utils
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from jaxmec.errors import ConfigError

#: Mesh axis names.
SEED_MESH_AXIS: str = "seed"
ENV_MESH_AXIS: str = "env"

#: State fields whose leaves are ``[S, num_envs, ...]`` (sharded over envs on axis 1).
ENV_BATCH_FIELDS: tuple[str, ...] = ("env_state", "obs", "ep_return")

#: ``--shard`` choices.
SHARD_MODES: tuple[str, ...] = ("auto", "env", "seed", "none")

COORDINATOR_ENV: str = "JAXMEC_COORDINATOR"
NUM_PROCESSES_ENV: str = "JAXMEC_NUM_PROCESSES"
PROCESS_ID_ENV: str = "JAXMEC_PROCESS_ID"


# ----------------------------------------------------------------------------- multi-host
def _env_int(name: str) -> int | None:
    v = os.environ.get(name)
    if v is None or not v.strip():
        return None
    try:
        return int(v)
    except ValueError as exc:
        raise ConfigError(f"${name}: expected an integer, got {v!r}") from exc


def initialize(
    coordinator: str | None = None,
    num_processes: int | None = None,
    process_id: int | None = None,
) -> bool:
    """Join a multi-process run (``jax.distributed.initialize``) if one is configured; returns whether.

    Arguments override ``$JAXMEC_COORDINATOR`` (``host:port`` of process 0),
    ``$JAXMEC_NUM_PROCESSES`` and ``$JAXMEC_PROCESS_ID``. Nothing configured (or
    one process): no-op, ``False``. Must run before any JAX computation. On CPU
    the cross-process collectives use gloo.
    """
    coordinator = coordinator or os.environ.get(COORDINATOR_ENV) or None
    num_processes = num_processes if num_processes is not None else _env_int(NUM_PROCESSES_ENV)
    process_id = process_id if process_id is not None else _env_int(PROCESS_ID_ENV)
    if coordinator is None and num_processes in (None, 1):
        return False
    if coordinator is None or num_processes is None or process_id is None:
        raise ConfigError(
            "multi-host: --coordinator ADDR:PORT, --num-processes P and --process-id I (or "
            f"${COORDINATOR_ENV}, ${NUM_PROCESSES_ENV}, ${PROCESS_ID_ENV}) must all be given"
        )
    if ":" not in coordinator:
        raise ConfigError(f"--coordinator: expected HOST:PORT, got {coordinator!r}")
    if num_processes < 1 or not 0 <= process_id < num_processes:
        raise ConfigError(
            f"--num-processes/--process-id: expected P >= 1 and 0 <= I < P, got P={num_processes}, I={process_id}"
        )

    if num_processes == 1:
        return False
    if os.environ.get("JAX_PLATFORMS", "cpu").split(",")[0] in ("cpu", ""):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator, num_processes=num_processes, process_id=process_id)
    return True


def process_index() -> int:
    """This process's index (0 without multi-host)."""

    return int(jax.process_index())


def is_primary() -> bool:
    """Whether this process writes the run directory's files (process 0)."""
    return process_index() == 0


def barrier(name: str) -> None:
    """Wait for every process (no-op with one process)."""

    if jax.process_count() > 1:
        multihost_utils.sync_global_devices(name)


def any_process(flag: int) -> int:
    """The largest ``flag`` over all processes (e.g. a received signal number; 0 = none)."""

    if jax.process_count() == 1:
        return int(flag)
    return int(np.max(multihost_utils.process_allgather(np.asarray(flag, np.int32))))


# ----------------------------------------------------------------------------- layout
@dataclasses.dataclass(frozen=True)
class Layout:
    """How a run is spread over devices: ``mesh`` is None for the plain 1-device path."""

    mesh: Any
    seed_shards: int = 1
    env_shards: int = 1

    @property
    def num_devices(self) -> int:
        return self.seed_shards * self.env_shards

    def describe(self) -> dict[str, Any]:
        """Facts for run.json."""

        return {
            "devices": self.num_devices,
            "seed_shards": self.seed_shards,
            "env_shards": self.env_shards,
            "processes": int(jax.process_count()),
            "platform": jax.devices()[0].platform,
        }


SINGLE = Layout(mesh=None)


def _mesh(devices: Sequence[Any], seed_shards: int, env_shards: int) -> Any:
    arr = np.asarray(list(devices), dtype=object).reshape(seed_shards, env_shards)
    return Mesh(arr, (SEED_MESH_AXIS, ENV_MESH_AXIS))


def _explicit_split(shard: str, num_seeds: int, num_envs: int, d: int, env_shardable: bool) -> tuple[int, int]:
    """``(seed shards, env shards)`` of ``--shard env`` / ``--shard seed`` over ``d`` devices (ConfigError unless
    the axis divides)."""
    if shard == "env":
        if not env_shardable:
            raise ConfigError("--shard env: this algorithm's state has no env-batch axis; use --shard seed")
        if num_envs % d:
            raise ConfigError(f"--shard env: ppo.num_envs ({num_envs}) must be divisible by the device count ({d})")
        return 1, d
    if num_seeds % d:
        raise ConfigError(f"--shard seed: num_seeds ({num_seeds}) must be divisible by the device count ({d})")
    return d, 1


def _auto_split(
    num_seeds: int, num_envs: int, d: int, explicit: bool, env_shardable: bool, quiet: bool
) -> tuple[int, int]:
    """``(seed shards, env shards)`` of ``--shard auto``: the seeds over ``gcd(num_seeds, d)`` devices, the envs
    over the rest where they divide (on CPU hosts, seeds only unless ``--devices`` asks for more)."""
    avail = jax.devices()
    multi = jax.process_count() > 1
    ds = math.gcd(num_seeds, d)
    de = d // ds
    if avail[0].platform == "cpu" and not explicit and not multi:
        # Host devices share the cores: env sharding adds collectives for nothing (measured 0.77x),
        # seed sharding only adds a second kernel stream (1.4-1.5x): seeds only, on gcd devices.
        de = 1
    if de > 1 and (not env_shardable or num_envs % de):
        why = (
            f"ppo.num_envs ({num_envs}) is not divisible by {de}"
            if env_shardable
            else "this algorithm's state has no env-batch axis"
        )
        if explicit or multi:
            raise ConfigError(
                f"--devices {d}: cannot split {num_seeds} seed(s) x {num_envs} envs over {d} devices "
                f"({why}); pick a divisible --devices / --envs / --seeds"
            )
        if not quiet:
            print(
                f"jaxmec: note: using {ds} of {d} devices ({why}); pass --envs divisible by the "
                f"device count to use them all",
                file=sys.stderr,
            )
        de = 1
    return ds, de


def make_layout(
    num_seeds: int,
    num_envs: int,
    shard: str = "auto",
    devices: int | None = None,
    env_shardable: bool = True,
    quiet: bool = False,
) -> Layout:
    """Choose the (seed, env) mesh for ``num_seeds`` seeds of ``num_envs`` envs (see the module doc).

    ``devices``: how many of ``jax.devices()`` to use (default all; ``1`` = the
    1-device path). ``env_shardable``: whether the algorithm's state has env-batch
    leaves (:data:`ENV_BATCH_FIELDS`). Raises ConfigError for an explicit request
    that does not divide; ``auto`` falls back with a note on stderr instead.
    """

    if shard not in SHARD_MODES:
        raise ConfigError(f"--shard: expected one of {', '.join(SHARD_MODES)}, got {shard!r}")
    avail = jax.devices()
    if devices is not None and not 1 <= devices <= len(avail):
        raise ConfigError(f"--devices: expected 1..{len(avail)} (the devices JAX sees), got {devices}")
    explicit = devices is not None
    d = len(avail) if devices is None else devices
    multi = jax.process_count() > 1
    if shard == "none" or d == 1:
        if multi:
            raise ConfigError(
                f"multi-host: {jax.process_count()} processes need a sharded run (--shard auto/env/seed "
                f"over all {len(avail)} devices), not --shard none or --devices 1"
            )
        return SINGLE
    if shard in ("env", "seed"):
        ds, de = _explicit_split(shard, num_seeds, num_envs, d, env_shardable)
    else:
        ds, de = _auto_split(num_seeds, num_envs, d, explicit, env_shardable, quiet)
        if ds * de == 1:
            return SINGLE
    if multi and ds * de != len(avail):  # pragma: no cover - guarded above
        raise ConfigError("multi-host: the run must use every device of every process")
    return Layout(mesh=_mesh(avail[: ds * de], ds, de), seed_shards=ds, env_shards=de)


def env_shardable(abstract_state: Any) -> bool:
    """Whether the state has env-batch fields (:data:`ENV_BATCH_FIELDS`)."""
    return any(hasattr(abstract_state, f) for f in ENV_BATCH_FIELDS)


# ----------------------------------------------------------------------------- shardings
def replicated(layout: Layout) -> Any:
    """The fully replicated ``NamedSharding`` of ``layout``."""
    return NamedSharding(layout.mesh, PartitionSpec())


def state_shardings(abstract_state: Any, layout: Layout) -> Any:
    """A ``NamedSharding`` per state leaf: seeds over ``"seed"``, env-batch leaves also over ``"env"`` (axis 1)."""
    seed = NamedSharding(layout.mesh, PartitionSpec(SEED_MESH_AXIS))
    seed_env = NamedSharding(layout.mesh, PartitionSpec(SEED_MESH_AXIS, ENV_MESH_AXIS))

    def leaf(_: Any, x: Any, env_field: bool) -> Any:
        if x.ndim == 0:
            return replicated(layout)
        return seed_env if env_field and x.ndim >= 2 else seed

    if (
        dataclasses.is_dataclass(abstract_state)
        and not isinstance(abstract_state, type)
        and env_shardable(abstract_state)
    ):
        parts = {}
        for f in dataclasses.fields(abstract_state):
            sub = getattr(abstract_state, f.name)
            is_env = f.name in ENV_BATCH_FIELDS
            parts[f.name] = jax.tree_util.tree_map_with_path(lambda p, x, e=is_env: leaf(p, x, e), sub)
        return dataclasses.replace(abstract_state, **parts)
    return jax.tree_util.tree_map_with_path(lambda p, x: leaf(p, x, False), abstract_state)


def seed_local(fn: Any, layout: Layout, shardings: Any, params_axes: Any = None) -> Any:
    """The seed-vmapped chunk ``fn(state, params)`` under ``jax.shard_map`` over the seed mesh axis, or ``None``
    where that does not apply (the layout shards envs, or a state leaf is not sharded over seeds).

    Each device then runs the program of its own seeds: the reductions over the seed ``vmap`` (the env's "any env
    done?" and PPO's "any truncation?" ``pmax``, which only decide whether a ``lax.cond`` branch runs) stay on the
    device instead of being an all-reduce across the devices every slot. The results are the same bit for bit
    (a branch skipped on a device is one none of its envs needs; ``tests/test_seed_local.py``), and on a busy host
    the devices do not wait for each other every slot (docs/performance.md). ``params_axes``:
    the ``vmap`` axes of ``params`` (``0``: one entry per replica, sharded like the seeds; ``None``: shared).
    """
    if layout.mesh is None or layout.env_shards != 1:
        return None
    state_specs = jax.tree.map(lambda sh: sh.spec, shardings)
    if any(not spec or spec[0] != SEED_MESH_AXIS for spec in jax.tree.leaves(state_specs, is_leaf=_is_spec)):
        return None

    def spec_of(axis: Any) -> PartitionSpec:
        if axis not in (0, None):
            raise ValueError(f"seed_local: params must be mapped on axis 0 or not at all, got {axis!r}")
        return PartitionSpec() if axis is None else PartitionSpec(SEED_MESH_AXIS)

    params_specs = (
        spec_of(None) if params_axes is None else jax.tree.map(spec_of, params_axes, is_leaf=lambda a: a is None)
    )
    return jax.shard_map(
        fn,
        mesh=layout.mesh,
        in_specs=(state_specs, params_specs),
        out_specs=(state_specs, PartitionSpec(SEED_MESH_AXIS)),
        check_vma=False,
    )


def _is_spec(x: Any) -> bool:
    return isinstance(x, PartitionSpec)


def with_shardings(abstract_state: Any, shardings: Any) -> Any:
    """``ShapeDtypeStruct``s of ``abstract_state`` carrying ``shardings`` (for orbax restores)."""
    return jax.tree.map(lambda x, s: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=s), abstract_state, shardings)


def put_replicated(tree: Any, layout: Layout) -> Any:
    """Host data (the same on every process) as arrays replicated over ``layout``'s mesh."""
    sh = replicated(layout)

    def put(x: Any) -> Any:
        a = np.asarray(jax.device_get(x))
        return jax.make_array_from_callback(a.shape, sh, lambda idx: a[idx])

    return jax.tree.map(put, tree)


def _finite(tree: Any) -> Any:
    oks = [jnp.all(jnp.isfinite(x)) for x in jax.tree.leaves(tree) if jnp.issubdtype(x.dtype, jnp.inexact)]
    return jnp.all(jnp.stack(oks)) if oks else jnp.asarray(True)


@functools.cache
def finite_program(layout: Layout) -> Any:
    """The jitted finiteness check of :func:`all_finite` on ``layout`` (one per layout)."""
    # One jitted function per layout: the training loop checks the parameters after every chunk, and a
    # fresh ``jax.jit`` per call would re-trace and re-lower each time (~0.4 s a chunk on 2 cores).
    return jax.jit(_finite, out_shardings=replicated(layout))


def all_finite(tree: Any, layout: Layout) -> bool:
    """Whether every float leaf of a (possibly sharded, multi-host) tree is finite."""
    return bool(jax.device_get(finite_program(layout)(tree)))
