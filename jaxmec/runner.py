"""The thin Python loop around jitted training chunks.

``run(cfg, out_dir)``: builds the env and the algorithm, then repeatedly calls
one jitted, seed-vmapped chunk of ``updates_per_chunk`` updates, and between
chunks: updates the tqdm bar (env-steps/s, mean MOS, episode return), writes
``metrics.jsonl`` / ``metrics.csv`` (one row per update and seed), and saves
orbax checkpoints of the *whole* state (parameters, optimiser state, env
states, observations, PRNG keys, update counters) every ``checkpoint_every``
updates. ``resume=True`` restores the latest checkpoint and continues; the
result equals an uninterrupted run (tests/test_train_cli.py and
tests/test_faults.py check it, the latter with SIGKILLs at random points).

Run directory layout::

    OUT/config.json       resolved TrainConfig (written first, atomically)
    OUT/run.json          facts: algorithm description, versions, num_updates, status
    OUT/metrics.jsonl     one JSON object per (update, seed)
    OUT/metrics.csv       the same as CSV
    OUT/checkpoints/<update>/   orbax checkpoints (latest ``keep_checkpoints``)
    OUT/.jaxmec.lock      advisory lock held by the training process

Fault handling (docs/reliability.md): every file is written atomically (temp
file + fsync + rename; orbax commits each checkpoint directory by renaming a
temporary one). Metrics are written *before* the checkpoint of the same
update, so a checkpoint always has its rows; on resume, rows after the
restored checkpoint are dropped and the files rewritten, unfinished orbax
temporaries and stale temp files are removed, and a checkpoint that fails to
restore is moved to ``OUT/checkpoints.corrupt/`` in favour of the previous
one. SIGINT/SIGTERM stop after the current chunk with a checkpoint (the
summary's ``interrupted`` names the signal; the CLI exits with 130/143). A
non-finite loss or parameter raises :class:`jaxmec.errors.TrainingError`
naming the update; the last good checkpoint is kept. Before anything is
compiled or written, :func:`estimate_memory` is compared with
:func:`jaxmec.memory.memory_limit` and an over-large run is refused.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import platform
import shutil
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, JaxmecError, TrainingError

# The memory estimate lives in jaxmec.memory; re-exported where the runner's callers find it.
from jaxmec.memory import MEMORY_LIMIT_ENV, check_memory, estimate_memory, parse_bytes  # noqa: F401

# The run folder's files and checkpoints live in jaxmec.rundir; re-exported where callers find them.
from jaxmec.rundir import (  # noqa: F401
    CSV_COLUMNS,
    RUN_FILES,
    _checkpoint_manager,
    _first_line,
    _json_value,
    _with_default_sharding,
    atomic_write_text,
    checkpoint_steps,
    read_metrics,
    remove_stale_temps,
    restore_latest_good,
    restore_state,
    write_metrics,
)
from jaxmec.train_config import TrainConfig, load_json, save_json, to_dict

#: Seconds between rewrites of the metrics files (and always at checkpoints / the end).
METRICS_FLUSH_S: float = 5.0

#: Loss-like metrics watched by the NaN guard. A key that has never been finite in a
#: run (``nan`` by design, e.g. a baseline's ``policy_loss``) is not watched.
LOSS_KEYS: tuple[str, ...] = ("policy_loss", "value_loss", "entropy", "approx_kl")

#: Test-only fault injection: the policy parameters are set to NaN just before this
#: update (1-based) runs, so the NaN guard must stop the run there.
FAULT_NAN_ENV: str = "JAXMEC_FAULT_NAN_AT_UPDATE"


LOCK_NAME: str = ".jaxmec.lock"


# ----------------------------------------------------------------------------- env
_SEED_AXIS_FIELDS = ("positions", "present", "speeds", "vehicle_ids", "block_density", "overflow")


def load_trace(scenario: str) -> Any:
    """The trace bank of a scenario: shipped name, ``.npz`` path, or ``synthetic``."""
    if scenario == "synthetic" or scenario.startswith("synthetic:"):
        from jaxmec.traces.synthetic import make_synthetic_trace

        seed = int(scenario.split(":", 1)[1]) if ":" in scenario else 0
        return make_synthetic_trace(seed, num_seeds=4, num_frames=240)
    from jaxmec.traces import load

    return load(scenario)


def split_trace(bank: Any, held_out: int) -> tuple[Any, Any]:
    """``(train_bank, eval_bank)``: the last ``held_out`` trace seeds are held out.

    With ``held_out == 0`` or a bank of ``<= held_out`` seeds, both are the full
    bank (evaluation then differs from training only in start frames).
    """
    s = bank.num_seeds
    if held_out <= 0 or s <= held_out:
        return bank, bank

    def sub(idx: slice) -> Any:
        return bank.replace(**{f: np.asarray(getattr(bank, f))[idx] for f in _SEED_AXIS_FIELDS})

    return sub(slice(0, s - held_out)), sub(slice(s - held_out, s))


def build_env(cfg: TrainConfig, split: str = "train", trace: Any = None) -> tuple[Any, Any]:
    """``(env, env_params)`` for the training (or held-out ``eval``) trace seeds."""
    import jax

    from jaxmec.env import EnvConfig, UAVMecEnv

    bank = trace if trace is not None else load_trace(cfg.scenario)
    train_bank, eval_bank = split_trace(bank, cfg.eval_trace_seeds)
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in cfg.env.items()}
    try:
        env_cfg = EnvConfig(num_uavs=cfg.num_uavs, **kw)
    except TypeError as exc:
        raise ConfigError(f"env: {exc} (see jaxmec.env_params.EnvConfig)") from exc
    except ConfigError as exc:
        raise ConfigError(f"env.{exc}") from exc
    env = UAVMecEnv(env_cfg, train_bank if split == "train" else eval_bank)
    try:
        params = env.default_params(**cfg.env_params)
    except TypeError as exc:
        raise ConfigError(f"env_params: {exc}") from exc
    except ConfigError as exc:
        raise ConfigError(f"env_params.{exc}") from exc
    if env_cfg.deployment == "qlearning" and cfg.env_params.get("deployment_cells") is None:
        cells = qlearning_deployment_cells(cfg, env_cfg, train_bank)
        params = params.replace(deployment_cells=jax.numpy.asarray(cells, jax.numpy.int32))
    if env_cfg.deployment in ("fixed", "qlearning"):
        env.check_params(params)
    return env, jax.device_put(params)


_DEPLOYMENT_CACHE: dict[str, Any] = {}


def qlearning_deployment_cells(cfg: TrainConfig, env_cfg: Any, train_bank: Any) -> Any:
    """``[N, 3]`` cells of ``deployment="qlearning"``, searched on the *training* trace seeds.

    Deterministic in ``cfg.seed``; the search's settings come from ``cfg.baselines["deployment"]``
    (:class:`jaxmec.baselines.deployment.DeploymentConfig` fields, plus ``num_frames``). Cached per
    process, so ``train`` and ``eval`` of one run (and its held-out split) use the same cells.
    """
    import jax

    from jaxmec.baselines.deployment import DeploymentConfig, fill_deployment_cells
    from jaxmec.env import UAVMecEnv

    opts = dict((getattr(cfg, "baselines", None) or {}).get("deployment", {}))
    num_frames = opts.pop("num_frames", 8)
    key = json.dumps([cfg.scenario, cfg.num_uavs, cfg.seed, cfg.env, cfg.env_params, opts, num_frames,
                      cfg.eval_trace_seeds], sort_keys=True, default=str)
    if key not in _DEPLOYMENT_CACHE:
        try:
            dcfg = DeploymentConfig(**opts)
        except TypeError as exc:
            raise ConfigError(
                f"baselines.deployment: {exc} (see jaxmec.baselines.deployment.DeploymentConfig)"
            ) from exc
        except ConfigError as exc:
            raise ConfigError(f"baselines.deployment.{exc}") from exc
        env = UAVMecEnv(env_cfg, train_bank)
        params = env.default_params(**cfg.env_params)
        k = jax.random.fold_in(jax.random.PRNGKey(cfg.seed), 0xDE9)
        _, result = fill_deployment_cells(env, params, k, dcfg, num_frames)
        _DEPLOYMENT_CACHE[key] = np.asarray(result.cells)
    return _DEPLOYMENT_CACHE[key]



# ----------------------------------------------------------------------------- run
def versions() -> dict[str, str]:
    """Versions of the stack (for run.json and benchmarks)."""
    import flax
    import jax
    import optax

    return {
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": str(os.cpu_count()),
    }


def check_run_dir(out_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> TrainConfig:
    """Validate the run directory without writing anything; returns the config to use.

    New run: refuses a non-empty directory unless ``overwrite`` (and a path that
    is a file). Resume: the saved config is used; ``cfg`` must equal it
    (ConfigError listing the differing fields otherwise).
    """
    out_dir = Path(out_dir)
    if resume:
        if not out_dir.is_dir():
            raise ConfigError(f"--resume: {out_dir} is not a run directory (it does not exist)")
        saved = load_json(out_dir / "config.json")
        a, b = to_dict(saved), to_dict(cfg)
        if "deployment_cells" in a["env_params"] and "deployment_cells" not in b["env_params"]:
            b["env_params"]["deployment_cells"] = a["env_params"]["deployment_cells"]  # searched at the start
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        if diff:
            raise ConfigError(
                f"--resume: the configuration differs from the run's saved config.json in "
                f"{', '.join(diff)}; resume continues the saved configuration unchanged"
            )
        return saved
    if out_dir.exists() and not out_dir.is_dir():
        raise JaxmecError(f"{out_dir}: exists and is not a directory")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise JaxmecError(
            f"{out_dir}: run directory exists and is not empty; pass --overwrite to replace "
            f"it or --resume to continue it"
        )
    return cfg


def prepare_run_dir(out_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> TrainConfig:
    """:func:`check_run_dir`, then (new run) create the directory and write ``config.json``."""
    out_dir = Path(out_dir)
    cfg = check_run_dir(out_dir, cfg, resume, overwrite)
    if not resume:
        create_run_dir(out_dir, cfg, overwrite)
    return cfg


def create_run_dir(out_dir: Path, cfg: TrainConfig, overwrite: bool) -> None:
    """(Re)create a new run's directory and write its ``config.json``."""
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:  # pragma: no cover - check_run_dir refused it already
            raise JaxmecError(f"{out_dir}: run directory exists and is not empty")
        if (out_dir / LOCK_NAME).exists():
            with run_lock(out_dir):  # refuses if another process is training there
                pass
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_json(cfg, out_dir / "config.json")


@contextlib.contextmanager
def run_lock(out_dir: Path) -> Iterator[None]:
    """Hold an exclusive advisory lock on ``OUT/.jaxmec.lock`` (one trainer per run directory)."""
    import fcntl

    path = Path(out_dir) / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            other = os.pread(fd, 32, 0).decode(errors="replace").strip() or "?"
            raise JaxmecError(
                f"{out_dir}: another jaxmec process (pid {other}) is training in this run "
                f"directory; wait for it or stop it first"
            ) from exc
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)  # releases the lock


def make_algorithm(cfg: TrainConfig, env: Any, env_params: Any) -> Any:
    """The registered algorithm of ``cfg.algo`` (model-building errors become ConfigError)."""
    from jaxmec import algorithms

    factory = algorithms.get(cfg.algo)
    try:
        return factory(cfg, env, env_params)
    except JaxmecError:
        raise
    except Exception as exc:  # noqa: BLE001 - e.g. a network that does not fit the obs shapes
        raise ConfigError(
            f"algo {cfg.algo!r}: cannot build the model for this configuration (check network.* "
            f"and env.*): {_first_line(exc)}"
        ) from exc


def init_states(cfg: TrainConfig, algo: Any, env_params: Any, out_shardings: Any = None) -> Any:
    """Initial states of all seeds (leading axis ``num_seeds``).

    ``out_shardings``: place the state so (:func:`jaxmec.distributed.state_shardings`); the
    keys are then split inside the jitted function (the same keys, no host-local input).
    """
    import jax

    if out_shardings is not None:
        def init_all(p: Any) -> Any:
            ks = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
            return jax.vmap(algo.init, in_axes=(0, None))(ks, p)

        return jax.jit(init_all, out_shardings=out_shardings)(env_params)
    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
    return jax.jit(jax.vmap(algo.init, in_axes=(0, None)))(keys, env_params)


def abstract_states(cfg: TrainConfig, algo: Any, env_params: Any) -> Any:
    """Shapes/dtypes of :func:`init_states` (traced, not compiled)."""
    import jax
    import orbax.checkpoint as ocp

    try:
        shapes = jax.eval_shape(lambda p: init_states(cfg, algo, p), env_params)
    except JaxmecError:
        raise
    except Exception as exc:  # noqa: BLE001
        raise ConfigError(
            f"algo {cfg.algo!r}: cannot build the training state for this configuration (check "
            f"network.*, ppo.* and env.*): {_first_line(exc)}"
        ) from exc
    return jax.tree.map(ocp.utils.to_shape_dtype_struct, shapes)


# ----------------------------------------------------------------------------- guards
class _StopOnSignal:
    """SIGINT/SIGTERM set ``signum`` (the loop then checkpoints and stops); a second one aborts."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict[int, Any] = {}

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is not None:
            raise KeyboardInterrupt
        self.signum = signum
        print(
            f"\njaxmec: {signal.Signals(signum).name} received: stopping after the current chunk and "
            f"writing a checkpoint (send it again to abort without one)",
            file=sys.stderr,
        )

    def __enter__(self) -> _StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def _nonfinite_params(params: Any) -> bool:
    import jax

    for x in jax.tree.leaves(params):
        a = np.asarray(x)
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            return True
    return False


def _poison_params(state: Any) -> Any:
    """Test hook (:data:`FAULT_NAN_ENV`): NaN parameters."""
    import jax
    import jax.numpy as jnp

    if not hasattr(state, "params") or not hasattr(state, "replace"):
        raise JaxmecError(f"${FAULT_NAN_ENV}: this algorithm's state has no 'params'")
    nan = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan) if jnp.issubdtype(x.dtype, jnp.floating) else x,
                       state.params)
    return state.replace(params=nan)


# ----------------------------------------------------------------------------- run
def run(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
    memory_limit: str | int | None = None,
    devices: int | None = None,
    shard: str = "auto",
) -> dict[str, Any]:
    """Train (or continue) a run in ``out_dir``; returns a summary dict.

    ``devices``/``shard``: how many devices (default all of ``jax.devices()``) and which
    axes to shard (``auto``, ``env``, ``seed``, ``none``); see :mod:`jaxmec.distributed`.

    ``stop_after``: stop after this many updates *in this call* (a checkpoint is
    written there), e.g. to split a run across sessions; ``--resume`` continues.
    ``memory_limit``: bytes (or ``"8G"``, ``"none"``), see :func:`jaxmec.memory.memory_limit`.
    The summary has ``interrupted`` = the signal's name when SIGINT/SIGTERM
    stopped the run (after a checkpoint). Raises TrainingError on a non-finite
    loss or parameter (nothing of that chunk is saved).
    """
    out_dir = Path(out_dir)
    if stop_after is not None and stop_after < 1:
        raise ConfigError(f"--stop-after-updates: expected a positive integer, got {stop_after}")
    # Everything that can fail on bad input happens before anything is written.
    cfg = check_run_dir(out_dir, cfg, resume, overwrite)
    env, env_params = build_env(cfg, "train")
    if env.config.deployment == "qlearning" and cfg.env_params.get("deployment_cells") is None:
        # Saved in config.json, so eval/render/resume start from the same cells without a new search.
        cells = np.asarray(env_params.deployment_cells).tolist()
        cfg = dataclasses.replace(cfg, env_params={**cfg.env_params, "deployment_cells": cells})
    algo = make_algorithm(cfg, env, env_params)
    abstract = abstract_states(cfg, algo, env_params)
    check_memory(estimate_memory(cfg, env, env_params, algo, abstract), memory_limit)
    from jaxmec import distributed

    layout = distributed.make_layout(
        cfg.num_seeds, cfg.ppo.num_envs, shard, devices, distributed.env_shardable(abstract)
    )
    primary = distributed.is_primary()
    distributed.barrier("jaxmec-run-dir-checked")  # every process checked before process 0 writes
    if not resume and primary:
        create_run_dir(out_dir, cfg, overwrite)
    distributed.barrier("jaxmec-run-dir-created")
    with run_lock(out_dir) if primary else contextlib.nullcontext():
        return _run_locked(cfg, out_dir, env, env_params, algo, abstract, resume, progress, stop_after,
                           layout=layout)


def _run_locked(
    cfg: TrainConfig,
    out_dir: Path,
    env: Any,
    env_params: Any,
    algo: Any,
    abstract: Any,
    resume: bool,
    progress: bool,
    stop_after: int | None,
    layout: Any = None,
) -> dict[str, Any]:
    import jax
    import orbax.checkpoint as ocp
    from tqdm import tqdm

    from jaxmec import distributed

    # Sharded runs (docs/scaling.md): the state, env_params and the chunk carry NamedShardings.
    layout = layout if layout is not None else distributed.SINGLE
    sharded = layout.mesh is not None
    primary = distributed.is_primary()
    multi = jax.process_count() > 1
    shardings = distributed.state_shardings(abstract, layout) if sharded else None
    if sharded:
        abstract = distributed.with_shardings(abstract, shardings)
        env_params = distributed.put_replicated(env_params, layout)

    total = algo.num_updates
    rows: list[dict[str, Any]] = []
    done_updates = 0
    wall_offset = 0.0
    state = None
    if resume:
        if primary:
            remove_stale_temps(out_dir)
        restored = restore_latest_good(out_dir, abstract, primary=primary)
        if restored is not None:
            state, done_updates = restored
        # Rows after the restored checkpoint are recomputed: drop them, keep one row per (update, seed).
        by_key = {(r["update"], r["seed"]): r for r in read_metrics(out_dir) if r["update"] <= done_updates}
        rows = [by_key[k] for k in sorted(by_key)]
        missing = done_updates * cfg.num_seeds - len(rows)
        if missing > 0:
            print(f"jaxmec: warning: {out_dir / 'metrics.jsonl'} lacks {missing} row(s) up to update "
                  f"{done_updates}; they are not recomputed", file=sys.stderr)
        if rows:
            wall_offset = float(rows[-1].get("wall_time_s") or 0.0)
        if primary:
            write_metrics(out_dir, rows)
        distributed.barrier("jaxmec-resume-prepared")
    if state is None:  # new run, or crashed before the first checkpoint: start over
        state = init_states(cfg, algo, env_params, out_shardings=shardings)
    run_info = {
        "algo": algo.name,
        "describe": algo.describe,
        "num_updates": total,
        "steps_per_update": algo.steps_per_update,
        "num_agents": env.num_agents,
        "num_actions": env.num_actions,
        "versions": versions(),
        "status": "running",
    }
    if sharded:
        run_info["layout"] = layout.describe()

    def write_info(**extra: Any) -> None:
        run_info.update(extra)
        if primary:
            atomic_write_text(out_dir / "run.json", json.dumps(run_info, indent=2) + "\n")

    write_info()

    mngr = _checkpoint_manager(out_dir, cfg.keep_checkpoints)
    chunks: dict[int, Any] = {}

    def get_chunk(k: int) -> Any:
        if k not in chunks:
            chunks[k] = distributed.jit_chunk(algo, k, layout, shardings)
        return chunks[k]

    last_saved = done_updates if (resume and done_updates) else -1

    def save(step: int) -> None:
        nonlocal last_saved
        if primary:
            write_metrics(out_dir, rows)  # first: a checkpoint always has its metrics rows
        if step in mngr.all_steps():  # pragma: no cover - e.g. a restored run stopped at once
            last_saved = step
            return
        mngr.save(step, args=ocp.args.StandardSave(state))
        mngr.wait_until_finished()
        last_saved = step

    fault_nan = os.environ.get(FAULT_NAN_ENV)
    fault_nan_at = int(fault_nan) if fault_nan and fault_nan.strip().isdigit() else None
    watched = {k for k in LOSS_KEYS if any(r.get(k) is not None for r in rows)}
    check_params = algo.policy_params(state) is not state

    target = total if stop_after is None else min(total, done_updates + stop_after)
    bar = tqdm(
        total=total, initial=done_updates, disable=not (progress and primary), unit="upd", dynamic_ncols=True
    )
    t_start = time.perf_counter()
    last_flush = t_start
    u = done_updates
    stopper = _StopOnSignal()
    agreed: list[int | None] = [None]  # multi-host: the signal all processes agreed on after a chunk

    def stop_sig() -> int | None:
        return agreed[0] if multi else stopper.signum

    try:
        with stopper:
            while u < target and stop_sig() is None:
                k = cfg.updates_per_chunk
                if cfg.checkpoint_every:
                    k = min(k, cfg.checkpoint_every - u % cfg.checkpoint_every)
                k = min(k, target - u)
                if fault_nan_at is not None and u < fault_nan_at <= u + k:
                    state = _poison_params(state)
                    if sharded:
                        state = jax.device_put(state, shardings)
                t0 = time.perf_counter()
                state, metrics = get_chunk(k)(state, env_params)
                metrics = jax.device_get(metrics)
                dt = time.perf_counter() - t0
                bad = _first_bad_update(metrics, watched, k)
                if bad is None and check_params and (
                    not distributed.all_finite(algo.policy_params(state), layout) if sharded
                    else _nonfinite_params(algo.policy_params(state))
                ):
                    bad = (0, "parameters")
                if bad is not None:
                    _diverged(out_dir, rows, write_info, u, k, bad, last_saved, primary=primary)
                sps = k * algo.steps_per_update * cfg.num_seeds / dt
                wall = wall_offset + time.perf_counter() - t_start
                for i in range(k):
                    for s in range(cfg.num_seeds):
                        row: dict[str, Any] = {
                            "update": u + i + 1,
                            "seed": s,
                            "env_steps": (u + i + 1) * algo.steps_per_update,
                        }
                        for name, v in metrics.items():
                            row[name] = float(np.asarray(v)[s, i])
                        row["sps"] = sps
                        row["wall_time_s"] = wall
                        rows.append(row)
                watched |= {k_ for k_ in LOSS_KEYS if k_ in metrics and np.isfinite(metrics[k_]).any()}
                u += k
                last = rows[-cfg.num_seeds :]
                mos = np.nanmean([r["mean_mos"] for r in last])
                rets = [r["episode_return"] for r in last if math.isfinite(r["episode_return"])]
                bar.set_postfix(
                    sps=f"{sps:,.0f}",
                    mos=f"{mos:.3f}",
                    ret=f"{np.mean(rets):.2f}" if rets else "-",
                    refresh=False,
                )
                bar.update(k)
                if (cfg.checkpoint_every and u % cfg.checkpoint_every == 0) or u == target:
                    save(u)
                    last_flush = time.perf_counter()
                elif time.perf_counter() - last_flush > METRICS_FLUSH_S:
                    if primary:
                        write_metrics(out_dir, rows)
                    last_flush = time.perf_counter()
                if multi:  # a signal to any process stops all of them at the same update
                    agreed[0] = distributed.any_process(stopper.signum or 0) or None
            if stop_sig() is not None and u != last_saved:
                save(u)
    finally:
        bar.close()
        mngr.close()
    signum = stop_sig()
    interrupted = signal.Signals(signum).name if signum is not None else None
    status = "finished" if u >= total else ("interrupted" if interrupted else "stopped")
    write_info(status=status, updates_done=u)
    last = rows[-cfg.num_seeds :] if rows else []
    summary = {
        "out_dir": str(out_dir),
        "updates": u,
        "num_updates": total,
        "mean_mos": float(np.nanmean([r["mean_mos"] for r in last])) if last else float("nan"),
        "wall_time_s": rows[-1]["wall_time_s"] if rows else 0.0,
    }
    if interrupted:
        summary["interrupted"] = interrupted
        summary["signal"] = int(signum)
    return summary


def _first_bad_update(metrics: dict[str, Any], watched: set[str], k: int) -> tuple[int, str] | None:
    """``(index in chunk, names)`` of the first update with a non-finite watched loss, else None.

    A loss key counts once it has been finite in this run (before or in this chunk).
    """
    bad_at: dict[int, list[str]] = {}
    for key in LOSS_KEYS:
        if key not in metrics:
            continue
        a = np.asarray(metrics[key], np.float64).reshape(-1, k)  # [seeds, K]
        fin = np.isfinite(a)
        if key not in watched and not fin.any():
            continue  # nan by design for this algorithm
        first_fin = int(np.argmax(fin.any(0))) if key not in watched else 0
        for i in range(first_fin, k):
            if not fin[:, i].all():
                bad_at.setdefault(i, []).append(key)
                break
    if not bad_at:
        return None
    i = min(bad_at)
    return i, ", ".join(bad_at[i])


def _diverged(
    out_dir: Path, rows: list[dict[str, Any]], write_info: Any, u: int, k: int,
    bad: tuple[int, str], last_saved: int, primary: bool = True,
) -> None:
    """Record the failure and raise TrainingError (the chunk's state is discarded)."""
    i, what = bad
    where = f"update {u + i + 1}" if what != "parameters" else f"updates {u + 1}-{u + k}"
    ckpt = (f"the last good checkpoint, checkpoints/{last_saved} (update {last_saved}), is kept"
            if last_saved > 0 else "no checkpoint had been written yet")
    msg = (f"training diverged: non-finite {what} at {where}; {ckpt}; nothing of that chunk was "
           f"saved. Lower ppo.lr, ppo.reward_scale or ppo.max_grad_norm (a new run), or resume with "
           f"--resume after fixing the cause")
    if primary:
        write_metrics(out_dir, rows)
    write_info(status="failed", error=msg, updates_done=u)
    raise TrainingError(msg)
