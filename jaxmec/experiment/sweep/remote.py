"""One sweep group as one task of the sweep's executor (:mod:`jaxmec.experiment.orchestration`): in the driver's
process, or as one Ray task (``jaxmec sweep --backend ray``; :mod:`jaxmec.experiment.ray_backend`).

The task runs, for its group: :func:`~jaxmec.experiment.sweep.train.train_group`
(the one compiled program of the group, resumed from the newest checkpoint its cells share), then,
unless ``--no-eval``, :func:`~jaxmec.experiment.sweep.evaluate.evaluate_group` on its trained cells. It
writes only in the group's cell folders and returns everything the driver writes to ``sweep.json`` (the
cells' ``on_cell`` updates in order, the group's result, the evaluations) and its log lines; the driver
(:mod:`jaxmec.experiment.sweep.run`) applies them as each task returns.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jaxmec.experiment.orchestration import keep_status
from jaxmec.experiment.sweep.evaluate import evaluate_group
from jaxmec.experiment.sweep.spec import SweepSpec
from jaxmec.experiment.sweep.train import train_group


def run_group(
    spec: SweepSpec,
    group_id: str,
    out: Path,
    statuses: dict[str, str],
    finished: tuple[str, ...],
    evaluate: bool,
    train_kwargs: dict[str, Any] | None = None,
    eval_kwargs: dict[str, Any] | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
    banks: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Train (if any of its cells is not in ``finished``) and evaluate (``evaluate``) group ``group_id``.

    ``statuses``: the cells' statuses in ``sweep.json`` when the task was queued. ``train_kwargs`` /
    ``eval_kwargs`` go to ``train_group`` / ``evaluate_group`` unchanged. Returns ``{"train": train_group's
    result or None (not trained), "cells": [(cell id, info)] (the on_cell calls, in order), "eval": {cell id:
    summary}, "eval_time_s": seconds or None, "log": [lines]}``; an interrupted group is not evaluated. In the
    driver's process (the inline executor), ``progress`` shows a progress bar, ``log`` gets the log lines as they
    come (``"log"`` is then empty) and ``banks`` caches the trace banks across groups.
    """
    group = next(g for g in spec.groups if g.id == group_id)
    status = dict(statuses)
    lines: list[str] = []
    updates: list[tuple[str, dict[str, Any]]] = []
    banks = {} if banks is None else banks
    log = log or lines.append

    def on_cell(cell: Any, info: dict[str, Any]) -> None:
        updates.append((cell.id, info))
        if not keep_status(status[cell.id], info["status"]):
            status[cell.id] = info["status"]

    trained = None
    if not all(status[c.id] in finished for c in group.cells):
        trained = train_group(spec, group, out, on_cell, banks, progress=progress, log=log, **(train_kwargs or {}))
    evals: dict[str, Any] = {}
    eval_time = None
    todo = {c.id for c in group.cells if status[c.id] == "trained"}
    if evaluate and todo and (trained is None or trained["status"] != "interrupted"):
        t0 = time.perf_counter()
        evals = evaluate_group(
            spec,
            group,
            out,
            banks,
            spec.options["eval_episodes"],
            spec.options["eval_seed"],
            todo,
            **(eval_kwargs or {}),
        )
        eval_time = time.perf_counter() - t0
    return {"train": trained, "cells": updates, "eval": evals, "eval_time_s": eval_time, "log": lines}
