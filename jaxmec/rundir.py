"""A run folder's files: atomic writes, the metrics table, and the orbax checkpoints (save, list,
restore, fall back past a corrupt one). Used by :mod:`jaxmec.runner` (which re-exports these names),
:mod:`jaxmec.sweep` and :mod:`jaxmec.evaluate`."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from jaxmec.errors import JaxmecError
from jaxmec.ppo import METRIC_NAMES

#: Columns of ``metrics.csv`` (and keys of every ``metrics.jsonl`` row).
CSV_COLUMNS: tuple[str, ...] = ("update", "seed", "env_steps", *METRIC_NAMES, "sps", "wall_time_s")
#: Files of a run directory written with :func:`atomic_write_text` (stale temps are removed).
RUN_FILES: tuple[str, ...] = ("config.json", "run.json", "metrics.jsonl", "metrics.csv")


# ----------------------------------------------------------------------------- files
def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder + fsync + rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename durable (best effort)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def remove_stale_temps(out_dir: Path) -> list[Path]:
    """Delete temp files left by an :func:`atomic_write_text` that was killed; returns them."""
    removed = []
    for name in RUN_FILES:
        for p in Path(out_dir).glob(f".{name}.*.tmp"):
            with contextlib.suppress(OSError):
                p.unlink()
                removed.append(p)
    return removed


def _json_value(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_metrics(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite ``metrics.jsonl`` and ``metrics.csv`` atomically from ``rows``."""
    lines = [json.dumps({k: _json_value(v) for k, v in r.items()}) for r in rows]
    atomic_write_text(out_dir / "metrics.jsonl", "".join(line + "\n" for line in lines))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})
    atomic_write_text(out_dir / "metrics.csv", buf.getvalue())


def read_metrics(out_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``metrics.jsonl`` (``None`` for missing/NaN values); [] if absent.

    Raises JaxmecError naming the file and line if a row is not a JSON object
    with integer ``update`` and ``seed``.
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


# ----------------------------------------------------------------------------- checkpoints
def _checkpoint_manager(out_dir: Path, keep: int, read_only: bool = False) -> Any:
    import orbax.checkpoint as ocp

    if read_only:  # (not orbax's read_only=True, which logs a warning on every use)
        opts = ocp.CheckpointManagerOptions(create=False)
    else:  # the training process (under run_lock) also removes unfinished saves
        opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True, cleanup_tmp_directories=True)
    return ocp.CheckpointManager((Path(out_dir) / "checkpoints").absolute(), options=opts)


def _first_line(exc: BaseException, n: int = 300) -> str:
    text = str(exc).strip().splitlines()
    msg = f"{type(exc).__name__}: {text[0] if text else ''}"
    return msg if len(msg) <= n else msg[: n - 3] + "..."


def checkpoint_steps(out_dir: Path) -> list[int]:
    """Finished checkpoint steps (ascending); orbax temporaries are ignored."""
    d = Path(out_dir) / "checkpoints"
    if not d.is_dir():
        return []
    return sorted(int(p.name) for p in d.iterdir() if p.is_dir() and p.name.isdigit())


def _with_default_sharding(abstract_state: Any) -> Any:
    """Leaves without a sharding restore onto the default device (whatever devices wrote them)."""
    import jax

    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])

    def fill(x: Any) -> Any:
        if not isinstance(x, jax.ShapeDtypeStruct) or getattr(x, "sharding", None) is not None:
            return x
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=dev)

    return jax.tree.map(fill, abstract_state)


def restore_state(out_dir: Path, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
    """Restore the latest (or ``step``) checkpoint into the structure of ``abstract_state``.

    Raises JaxmecError if there is none, or naming the checkpoint and the cause if
    it cannot be restored (corrupt, or written by a different configuration).
    """
    import orbax.checkpoint as ocp

    steps = checkpoint_steps(out_dir)
    step = (steps[-1] if steps else None) if step is None else step
    if step is None:
        raise JaxmecError(f"{out_dir}: no checkpoint to restore")
    if step not in steps:
        raise JaxmecError(f"{out_dir}: no checkpoint {step} (found: {steps or 'none'})")
    abstract_state = _with_default_sharding(abstract_state)
    mngr = _checkpoint_manager(out_dir, 1000, read_only=True)
    try:
        state = mngr.restore(step, args=ocp.args.StandardRestore(abstract_state))
    except Exception as exc:  # noqa: BLE001 - orbax/tensorstore raise many kinds
        raise JaxmecError(
            f"{Path(out_dir) / 'checkpoints' / str(step)}: cannot restore this checkpoint into the "
            f"training state of the run's configuration (corrupt, or written by a different "
            f"config or jaxmec version): {_first_line(exc)}"
        ) from exc
    finally:
        mngr.close()
    return state, int(step)


def restore_latest_good(out_dir: Path, abstract_state: Any, primary: bool = True) -> tuple[Any, int] | None:
    """Restore the newest checkpoint that restores; newer broken ones move to ``checkpoints.corrupt/``.

    Returns None when there is no checkpoint. If none restores, raises the newest
    one's error and moves nothing (e.g. a run dir from an incompatible config).
    ``primary=False`` (multi-host processes other than 0): restore, move nothing.
    """
    steps = checkpoint_steps(out_dir)
    errors: list[tuple[int, JaxmecError]] = []
    for step in reversed(steps):
        try:
            result = restore_state(out_dir, abstract_state, step)
        except JaxmecError as exc:
            errors.append((step, exc))
            continue
        if errors and primary:
            aside = Path(out_dir) / "checkpoints.corrupt"
            aside.mkdir(exist_ok=True)
            for bad, exc in errors:
                dst = aside / f"{bad}-{int(time.time())}"
                os.replace(Path(out_dir) / "checkpoints" / str(bad), dst)
                print(f"jaxmec: warning: {exc}; moved it to {dst}, resuming from checkpoint {step}",
                      file=sys.stderr)
        return result
    if errors:
        raise errors[0][1]
    return None
