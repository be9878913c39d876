"""Guards of the training loop: stop cleanly on SIGINT/SIGTERM, detect divergence.

* :class:`StopOnSignal`: the first SIGINT/SIGTERM asks the loop to stop after the current chunk
  (with a checkpoint); a second one aborts at once.
* :func:`first_bad_update` / :func:`nonfinite`: a non-finite watched loss or parameter; the loop
  then records the failure and keeps the last good checkpoint.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import Any

import jax
import numpy as np


class StopOnSignal:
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

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in self.SIGNALS:
                self._old[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc: Any) -> None:
        for sig, old in self._old.items():
            signal.signal(sig, old)


def first_bad_update(
    metrics: dict[str, Any], watched: set[str], loss_names: tuple[str, ...], k: int
) -> tuple[int, str] | None:
    """``(index in chunk, names)`` of the first update with a non-finite watched loss, else None.

    ``metrics``: ``name -> [seeds, k]``. A loss counts once it has been finite in this run
    (``watched``: before this chunk; or earlier in it).
    """
    bad_at: dict[int, list[str]] = {}
    for key in loss_names:
        if key not in metrics:
            continue
        a = np.asarray(metrics[key], np.float64).reshape(-1, k)  # [seeds, K]
        fin = np.isfinite(a)
        if key not in watched and not fin.any():
            continue  # never finite yet: not a loss of this run
        first_fin = int(np.argmax(fin.any(0))) if key not in watched else 0
        for i in range(first_fin, k):
            if not fin[:, i].all():
                bad_at.setdefault(i, []).append(key)
                break
    if not bad_at:
        return None
    i = min(bad_at)
    return i, ", ".join(bad_at[i])


def nonfinite(tree: Any) -> bool:
    """Whether any float leaf of a (host-readable) pytree holds a NaN or infinity."""
    for x in jax.tree.leaves(tree):
        a = np.asarray(x)
        if a.dtype.kind in "fc" and not np.isfinite(a).all():
            return True
    return False
