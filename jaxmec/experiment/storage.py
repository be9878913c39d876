"""The run folder's storage: its estimated size, the free space, and one clear error when a write fails.

A full disk, a quota or an unwritable run folder during a checkpoint or metrics write becomes one
:class:`~jaxmec.errors.StorageError` (exit status 2): it names the path, the free space and the space a
checkpoint needs, removes the unfinished checkpoint, and says that ``--resume`` continues from the last
checkpoint once the cause is fixed. Before training, :func:`warn_if_short` compares the free space with
:func:`estimate_run_bytes`.
"""

from __future__ import annotations

import errno
import os
import shutil
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jax
import numpy as np

from jaxmec.errors import StorageError

#: The ``errno`` values that mean the folder cannot take the write (space, quota, permissions, read-only).
STORAGE_ERRNOS: frozenset[int] = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EACCES, errno.EPERM})
#: Bytes of one metrics row in ``metrics.jsonl`` plus ``metrics.csv`` (a generous bound: ~20 metrics).
ROW_BYTES: int = 1200
#: Orbax's per-checkpoint overhead beyond the arrays (metadata, manifest, tensorstore chunk headers).
CHECKPOINT_OVERHEAD_BYTES: int = 64 * 1024


def _causes(exc: BaseException) -> Iterator[BaseException]:
    """``exc``, its causes and contexts, and the members of exception groups, each once."""
    seen: set[int] = set()
    todo = [exc]
    while todo:
        e = todo.pop()
        if id(e) in seen:
            continue
        seen.add(id(e))
        yield e
        todo += [c for c in (e.__cause__, e.__context__) if c is not None]
        todo += list(getattr(e, "exceptions", ()))


def storage_cause(exc: BaseException) -> OSError | None:
    """The ``OSError`` behind ``exc`` that says the storage refused a write (:data:`STORAGE_ERRNOS`), if any;
    orbax and tensorstore wrap it, or only name it in their message."""
    for e in _causes(exc):
        if isinstance(e, OSError) and e.errno in STORAGE_ERRNOS:
            return e
    for e in _causes(exc):
        text = str(e)
        for code in STORAGE_ERRNOS:
            if errno.errorcode[code] in text or _strerror(code) in text:
                return OSError(code, _strerror(code))
    return None


def _strerror(code: int) -> str:
    return os.strerror(code)


def free_bytes(path: Path) -> int:
    """Free bytes for an unprivileged writer on the filesystem of ``path`` (or of its nearest existing parent)."""
    p = Path(path).absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return int(shutil.disk_usage(p).free)


def _nbytes(x: Any) -> int:
    shape, dtype = getattr(x, "shape", None), getattr(x, "dtype", None)
    if shape is None or dtype is None:
        return int(np.asarray(x).nbytes)
    try:
        itemsize = np.dtype(dtype).itemsize
    except TypeError:  # a typed PRNG key: two uint32 words
        itemsize = 8
    return int(np.prod(shape, dtype=np.int64)) * itemsize


def state_bytes(state: Any) -> int:
    """Bytes of a training state, or of its shapes (``jax.ShapeDtypeStruct`` leaves): what one checkpoint's
    arrays hold."""
    return sum(_nbytes(x) for x in jax.tree.leaves(state))


def estimate_run_bytes(checkpoint_bytes: int, keep: int, num_checkpoints: int, rows: int) -> int:
    """The run folder's size at its largest: the checkpoints kept at once (``min(keep, num_checkpoints)``, plus
    one being written) and the metrics files of ``rows`` rows."""
    kept = min(max(keep, 1), max(num_checkpoints, 1)) + 1
    return kept * (checkpoint_bytes + CHECKPOINT_OVERHEAD_BYTES) + rows * ROW_BYTES


def fmt_bytes(n: float) -> str:
    """``1.5 MiB``-style size."""
    for unit in ("B", "KiB", "MiB", "GiB"):
        if abs(n) < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    raise AssertionError("unreachable")


def warn_if_short(out_dir: Path, need: int) -> bool:
    """Warn on stderr when the filesystem of ``out_dir`` has less free space than ``need`` bytes; whether it did."""
    free = free_bytes(out_dir)
    if free >= need:
        return False
    print(
        f"jaxmec: warning: {out_dir}: {fmt_bytes(free)} free, but the run folder may grow to about "
        f"{fmt_bytes(need)} (checkpoints and metrics); a write that runs out of space stops the run with a "
        "checkpoint kept, and --resume continues it once space is freed",
        file=sys.stderr,
    )
    return True


def remove_unfinished_checkpoints(out_dir: Path) -> list[Path]:
    """Delete orbax's temporary checkpoint folders in ``OUT/checkpoints`` (an interrupted save); returns them."""
    d = Path(out_dir) / "checkpoints"
    gone = sorted(p for p in d.glob("*.orbax-checkpoint-tmp*")) if d.is_dir() else []
    for p in gone:
        shutil.rmtree(p, ignore_errors=True)
    return gone


def storage_error(path: Path, cause: OSError, need: int, last_checkpoint: int, started: bool = True) -> StorageError:
    """The one error of a write that the storage refused: the path, the cause, the free and needed space, and
    how to continue (``started``: the run folder exists, so ``--resume`` continues it)."""
    head = (
        f"cannot write {path}: {cause.strerror or cause} ({fmt_bytes(free_bytes(path))} free there; one checkpoint "
        f"of this run needs about {fmt_bytes(need)})"
    )
    if not started:
        return StorageError(f"{head}; nothing was written. Free space (or make the folder writable) and rerun")
    kept = (
        f"the run stands at its last checkpoint, update {last_checkpoint}"
        if last_checkpoint > 0
        else "no checkpoint had been written yet"
    )
    return StorageError(
        f"{head}; {kept}, and the unfinished write was removed. Free space (or make the folder writable) and "
        "rerun the same command with --resume"
    )
