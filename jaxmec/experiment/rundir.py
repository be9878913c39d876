"""A run folder: its files, its lock, its metrics table and its orbax checkpoints.

Layout::

    OUT/config.json       resolved TrainConfig (written first, atomically)
    OUT/run.json          facts: algorithm description, versions, num_updates, status
    OUT/metrics.jsonl     one JSON object per (update, seed)
    OUT/metrics.csv       the same as CSV; columns from the algorithm's metric schema
    OUT/checkpoints/<update>/   orbax checkpoints (latest ``keep_checkpoints``)
    OUT/.jaxmec.lock      advisory lock held by the training process

Every file is written atomically (:func:`~jaxmec.experiment.files.atomic_write_text`; orbax
commits each checkpoint directory by renaming a temporary one). Every reader of a checkpoint
(resume, eval, render, sweep, export) goes through :func:`restore_latest_good`: the newest
checkpoint that restores, newer broken ones moved to ``OUT/checkpoints.corrupt/``.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import fcntl
import gc
import io
import json
import logging
import math
import os
import platform
import shutil
import sys
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import absl.logging
import flax
import jax
import numpy as np
import optax
import orbax.checkpoint as ocp

from jaxmec.errors import ConfigError, JaxmecError, first_line
from jaxmec.experiment.config import TrainConfig, config_dict, load_json, save_json
from jaxmec.experiment.files import atomic_write_text

#: Files of a run directory written with :func:`atomic_write_text` (stale temps are removed).
RUN_FILES: tuple[str, ...] = ("config.json", "run.json", "metrics.jsonl", "metrics.csv")
LOCK_NAME: str = ".jaxmec.lock"
#: Bookkeeping columns of every metrics row, around the algorithm's own metrics.
ROW_KEYS: tuple[str, ...] = ("update", "seed", "env_steps")
TIMING_KEYS: tuple[str, ...] = ("sps", "wall_time_s")


def csv_columns(metric_names: Sequence[str]) -> tuple[str, ...]:
    """Columns of ``metrics.csv`` for an algorithm with ``metric_names``."""
    return (*ROW_KEYS, *metric_names, *TIMING_KEYS)


def versions() -> dict[str, str]:
    """Versions of the stack (for run.json and benchmarks)."""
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


# ----------------------------------------------------------------------------- the folder
def check_run_dir(out_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> TrainConfig:
    """Validate the run directory without writing anything; returns the config to use.

    New run: refuses a non-empty directory unless ``overwrite`` (and a path that is a file).
    Resume: the saved config is used; ``cfg`` must equal it (ConfigError listing the differing
    fields otherwise; the searched ``env_params.deployment_cells`` of the saved run count as given),
    except for a larger ``total_steps``: that *extends* the run (:func:`extension_of`), and ``cfg``
    (the saved config with the new budget) is returned.
    """
    out_dir = Path(out_dir)
    if resume:
        if not out_dir.is_dir():
            raise ConfigError(f"--resume: {out_dir} is not a run directory (it does not exist)")
        saved = load_json(out_dir / "config.json")
        a, b = config_dict(saved), config_dict(cfg)
        if a["env_params"]["deployment_cells"] is not None and b["env_params"]["deployment_cells"] is None:
            b["env_params"]["deployment_cells"] = a["env_params"]["deployment_cells"]
        diff = [k for k in _differing_fields(a, b) if k != "total_steps"]
        if diff:
            raise ConfigError(
                f"--resume: the configuration differs from the run's saved config.json in "
                f"{', '.join(diff)}; resume continues the saved configuration unchanged (only "
                f"--total-steps may grow, to extend the run)"
            )
        if cfg.total_steps < saved.total_steps:
            raise ConfigError(
                f"--total-steps: {cfg.total_steps} is below the run's budget of {saved.total_steps} env slots "
                f"per seed ({out_dir / 'config.json'}); a run can be extended, not shortened"
            )
        return dataclasses.replace(saved, total_steps=cfg.total_steps)
    if out_dir.exists() and not out_dir.is_dir():
        raise JaxmecError(f"{out_dir}: exists and is not a directory")
    if out_dir.exists() and any(out_dir.iterdir()) and not overwrite:
        raise JaxmecError(
            f"{out_dir}: run directory exists and is not empty; pass --overwrite to replace "
            f"it or --resume to continue it"
        )
    return cfg


def _differing_fields(a: dict[str, Any], b: dict[str, Any], prefix: str = "") -> list[str]:
    """Dotted names of the fields where the nested config dicts ``a`` and ``b`` differ (sorted)."""
    out: list[str] = []
    for k in sorted(set(a) | set(b)):
        va, vb = a.get(k), b.get(k)
        if isinstance(va, dict) and isinstance(vb, dict):
            out += _differing_fields(va, vb, f"{prefix}{k}.")
        elif va != vb:
            out.append(f"{prefix}{k}")
    return out


def extension_of(out_dir: Path, cfg: TrainConfig) -> dict[str, int] | None:
    """The extension a resume with ``cfg`` makes of the run in ``out_dir``, or None.

    ``{"from_total_steps": T0, "to_total_steps": T}`` when ``cfg.total_steps`` exceeds the saved
    ``config.json``'s ``T0`` (what :func:`check_run_dir` allowed).
    """
    saved = load_json(Path(out_dir) / "config.json")
    if cfg.total_steps == saved.total_steps:
        return None
    return {"from_total_steps": int(saved.total_steps), "to_total_steps": int(cfg.total_steps)}


def read_run_info(out_dir: Path) -> dict[str, Any]:
    """``OUT/run.json`` as a dict (empty when missing or unreadable: it holds facts, not state)."""
    try:
        data = json.loads((Path(out_dir) / "run.json").read_text())
    except (OSError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}


def create_run_dir(out_dir: Path, cfg: TrainConfig, overwrite: bool) -> None:
    """(Re)create a new run's directory and write its ``config.json``."""
    out_dir = Path(out_dir)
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


def remove_stale_temps(out_dir: Path) -> list[Path]:
    """Delete temp files left by an :func:`atomic_write_text` that was killed; returns them."""
    removed = []
    for name in RUN_FILES:
        for p in Path(out_dir).glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


def write_run_info(out_dir: Path, info: dict[str, Any]) -> None:
    """``OUT/run.json``."""
    atomic_write_text(Path(out_dir) / "run.json", json.dumps(info, indent=2) + "\n")


# ----------------------------------------------------------------------------- metrics
def _json_value(x: Any) -> Any:
    return None if isinstance(x, float) and not math.isfinite(x) else x


def write_metrics(out_dir: Path, rows: list[dict[str, Any]], columns: Sequence[str]) -> None:
    """Rewrite ``metrics.jsonl`` and ``metrics.csv`` (with ``columns``) atomically from ``rows``."""
    out_dir = Path(out_dir)
    lines = [json.dumps({k: _json_value(v) for k, v in r.items()}) for r in rows]
    atomic_write_text(out_dir / "metrics.jsonl", "".join(line + "\n" for line in lines))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns})
    atomic_write_text(out_dir / "metrics.csv", buf.getvalue())


def read_metrics(out_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``metrics.jsonl`` (``None`` for missing/NaN values); [] if absent.

    Raises JaxmecError naming the file and line if a row is not a JSON object with integer
    ``update`` and ``seed``.
    """
    p = Path(out_dir) / "metrics.jsonl"
    if not p.is_file():
        return []
    rows = []
    for i, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as exc:
            raise JaxmecError(f"{p}: line {i}: not valid JSON ({exc})") from exc
        if not (
            isinstance(row, dict)
            and all(isinstance(row.get(k), int) and not isinstance(row.get(k), bool) for k in ("update", "seed"))
        ):
            raise JaxmecError(f"{p}: line {i}: expected an object with integer 'update' and 'seed'")
        rows.append(row)
    return rows


def rows_up_to(out_dir: Path, update: int) -> list[dict[str, Any]]:
    """The metric rows of updates ``<= update``, one per (update, seed), in order."""
    by_key = {(r["update"], r["seed"]): r for r in read_metrics(out_dir) if r["update"] <= update}
    return [by_key[k] for k in sorted(by_key)]


# ----------------------------------------------------------------------------- checkpoints
def checkpoint_manager(out_dir: Path, keep: int = 1000, read_only: bool = False) -> Any:
    """An orbax ``CheckpointManager`` of ``OUT/checkpoints`` (``read_only``: creates and deletes nothing)."""
    if read_only:  # (not orbax's read_only=True, which logs a warning on every use)
        absl.logging.set_verbosity(absl.logging.ERROR)
        opts = ocp.CheckpointManagerOptions(create=False)
    else:  # the training process (under run_lock) also removes unfinished saves
        # Synchronous saves: the loop waits for every save anyway, and a failed write (a full disk) then raises
        # here, in the training thread, instead of in orbax's background writers.
        opts = ocp.CheckpointManagerOptions(
            max_to_keep=keep, create=True, cleanup_tmp_directories=True, enable_async_checkpointing=False
        )
    return ocp.CheckpointManager((Path(out_dir) / "checkpoints").absolute(), options=opts)


def checkpoint_steps(out_dir: Path) -> list[int]:
    """Finished checkpoint steps (ascending); orbax temporaries are ignored."""
    d = Path(out_dir) / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def _with_default_sharding(abstract_state: Any) -> Any:
    """Leaves without a sharding restore onto the default device (whatever devices wrote them)."""
    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])

    def fill(x: Any) -> Any:
        if not isinstance(x, jax.ShapeDtypeStruct) or getattr(x, "sharding", None) is not None:
            return x
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=dev)

    return jax.tree.map(fill, abstract_state)


def _is_closed_loop_noise(exc_type: type | None, exc: BaseException | None) -> bool:
    return exc_type is RuntimeError and str(exc) == "Event loop is closed"


def _install_orbax_noise_filter() -> None:
    """Silence what a failed orbax restore leaves behind (once per process).

    When one array of a checkpoint fails to read, orbax ends its event loop while TensorStore still
    completes the other reads; their callbacks then hit the closed loop from TensorStore's threads,
    which reports ``RuntimeError: Event loop is closed`` tracebacks through ``sys.unraisablehook``,
    and asyncio logs "Future/Task exception was never retrieved". jaxmec has already reported the bad
    checkpoint by then, so exactly these two are dropped; everything else is reported as before.
    """
    if getattr(sys.unraisablehook, "_jaxmec_filter", False):
        return
    previous = sys.unraisablehook

    def hook(unraisable: Any) -> None:
        if not _is_closed_loop_noise(unraisable.exc_type, unraisable.exc_value):
            previous(unraisable)

    hook._jaxmec_filter = True  # type: ignore[attr-defined]
    sys.unraisablehook = hook

    class _DropUnretrieved(logging.Filter):
        def filter(self, record: logging.LogRecord) -> bool:
            return not str(record.msg).startswith(
                ("Future exception was never retrieved", "Task exception was never retrieved")
            )

    logging.getLogger("asyncio").addFilter(_DropUnretrieved())


def restore_state(out_dir: Path, abstract_state: Any, step: int) -> Any:
    """Restore checkpoint ``step`` into the structure of ``abstract_state``.

    Raises JaxmecError naming the checkpoint and the cause if it cannot be restored (corrupt, or
    written by a different configuration).
    """
    if step not in checkpoint_steps(out_dir):
        raise JaxmecError(f"{out_dir}: no checkpoint {step} (found: {checkpoint_steps(out_dir) or 'none'})")
    _install_orbax_noise_filter()
    mngr = checkpoint_manager(out_dir, read_only=True)
    try:
        return mngr.restore(step, args=ocp.args.StandardRestore(_with_default_sharding(abstract_state)))
    except Exception as exc:  # noqa: BLE001 - orbax/tensorstore raise many kinds
        time.sleep(0.2)  # let TensorStore finish the reads still in flight (their noise is filtered)
        gc.collect()
        raise JaxmecError(
            f"{Path(out_dir) / 'checkpoints' / str(step)}: cannot restore this checkpoint into the "
            f"training state of the run's configuration (corrupt, or written by a different "
            f"config or jaxmec version): {first_line(exc)}"
        ) from None
    finally:
        mngr.close()


def restore_latest_good(
    out_dir: Path,
    abstract_state: Any,
    steps: Sequence[int] | None = None,
    move_corrupt: bool = True,
    verb: str = "resuming from",
) -> tuple[Any, int] | None:
    """``(state, step)`` of the newest checkpoint (among ``steps``, default all) that restores.

    Newer ones that fail are moved to ``OUT/checkpoints.corrupt/`` (``move_corrupt``; a reader that
    does not hold the run's lock, or a multi-host process other than 0, passes False) with a warning.
    Returns None when there is no checkpoint; if none restores, raises the newest one's error and
    moves nothing (e.g. a run folder of an incompatible config).
    """
    steps = checkpoint_steps(out_dir) if steps is None else sorted(steps)
    errors: list[tuple[int, JaxmecError]] = []
    for step in reversed(steps):
        try:
            state = restore_state(out_dir, abstract_state, step)
        except JaxmecError as exc:
            errors.append((step, exc))
            continue
        for bad, err in errors:
            if move_corrupt:
                aside = Path(out_dir) / "checkpoints.corrupt"
                aside.mkdir(exist_ok=True)
                dst = aside / f"{bad}-{int(time.time())}"
                os.replace(Path(out_dir) / "checkpoints" / str(bad), dst)
                print(f"jaxmec: warning: {err}; moved it to {dst}, {verb} checkpoint {step}", file=sys.stderr)
            else:
                print(f"jaxmec: warning: {err}; {verb} checkpoint {step}", file=sys.stderr)
        return state, step
    if errors:
        raise errors[0][1]
    return None


def load_trained_state(out_dir: Path, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
    """``(state, step)`` of a run's newest good checkpoint (or exactly ``step``), for readers (eval, render, export)."""
    if step is not None:
        return restore_state(out_dir, abstract_state, step), step
    restored = restore_latest_good(out_dir, abstract_state, move_corrupt=False, verb="using")
    if restored is None:
        raise JaxmecError(f"{out_dir}: no checkpoint to restore (has this run trained?)")
    return restored
