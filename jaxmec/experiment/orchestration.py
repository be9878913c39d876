"""One orchestration for sweeps and reproductions: the job table on disk and the executors that run its jobs.

**The job table** (:class:`JobTable`) is one JSON file in the output folder (``sweep.json`` of a sweep,
``jobs.json`` of a reproduction), rewritten atomically after every change. It holds the spec that made the
jobs (``"spec"``: the sweep's tables, or the reproduction's profile) and the state of every job, each with a
``status`` of :data:`STATUSES`. :func:`open_folder` applies the one set of rules for an output folder:

* a new folder (or an empty one) gets a new table;
* a folder whose table holds the same spec is resumed: finished jobs are kept, the others continue from their
  run folders' checkpoints;
* a folder whose table holds another spec is refused, naming the fields that differ (dotted paths);
* any other non-empty folder is refused;
* ``overwrite`` removes the folder first (refused while a command holds its lock).

**The executors** (:class:`Executor`) run a list of :class:`~jaxmec.experiment.ray_backend.Task` (a name, a
module-level function and its arguments) and hand each result to ``record(task, result)`` in this process as
it arrives; ``record`` writes the table, so a killed driver loses no finished job, and returns False when the
result says the job was stopped by a signal (nothing more is started then). :class:`InlineExecutor` runs the
tasks in this process, in order; :class:`PoolExecutor` in ``W`` spawned worker processes, each on one CPU
device; :class:`RayExecutor` as Ray tasks, retried on a lost node (:mod:`jaxmec.experiment.ray_backend`).
``run`` returns True when the run was interrupted (Ctrl-C, or a job stopped by a signal).
"""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import shutil
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any, Literal, Protocol

from jaxmec.errors import ConfigError
from jaxmec.experiment import ray_backend, rundir
from jaxmec.experiment.files import atomic_write_text, read_json
from jaxmec.experiment.ray_backend import Task

#: Job statuses: ``pending`` -> ``running`` -> ``trained`` -> ``done`` (evaluated); or ``failed`` (the job
#: raised; its error is recorded) / ``interrupted`` (stopped by a signal after a checkpoint).
STATUSES: tuple[str, ...] = ("pending", "running", "trained", "done", "failed", "interrupted")
#: Statuses whose training a rerun does not repeat.
FINISHED: tuple[str, ...] = ("trained", "done", "failed")

#: ``record(task, result) -> go on``: what an executor calls with each result.
Record = Callable[[Task, Any], bool]


def keep_status(old: str, new: str) -> bool:
    """Whether a job keeps its status ``old`` when a rerun reports ``new``: a job finished before, whose final
    checkpoint the rerun only reloads, keeps its results."""
    return old in FINISHED and new == "trained"


def spec_difference(saved: Any, now: Any, prefix: str = "") -> list[str]:
    """The dotted paths where two JSON specs differ (``[]``: equal); a list differs as a whole."""
    if isinstance(saved, dict) and isinstance(now, dict):
        out: list[str] = []
        for key in sorted(set(saved) | set(now)):
            out += spec_difference(saved.get(key), now.get(key), f"{prefix}{key}.")
        return out
    return [] if saved == now else [prefix.rstrip(".") or "the spec"]


class JobTable:
    """A job table file: ``{"version": 1, "spec": ..., ...}`` (the rest is the caller's layout)."""

    VERSION: int = 1

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = Path(path)
        self.data = data

    @classmethod
    def create(cls, path: Path, spec: Any, **sections: Any) -> JobTable:
        """A new table for ``spec`` with the caller's ``sections``, written at once."""
        table = cls(path, {"version": cls.VERSION, "spec": spec, **sections})
        table.save()
        return table

    @classmethod
    def load(cls, path: Path, what: str) -> JobTable:
        """The table at ``path``; ConfigError naming the file if it is missing, damaged or not a table."""
        data = read_json(path, what, fix="rerun with --overwrite to start over")
        if not isinstance(data, dict) or "spec" not in data:
            raise ConfigError(f"{path}: not a jaxmec job table (no spec); rerun with --overwrite to start over")
        return cls(path, data)

    @property
    def spec(self) -> Any:
        """The spec that made the jobs."""
        return self.data["spec"]

    def save(self) -> None:
        """Rewrite the file atomically (non-finite floats become null)."""
        atomic_write_text(self.path, json.dumps(_json_safe(self.data), indent=2) + "\n")


def _json_safe(x: Any) -> Any:
    """``x`` with non-finite floats replaced by None (recursively)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def open_folder(
    out: Path,
    spec: Any,
    table_name: str,
    what: str,
    overwrite: bool = False,
    resume: bool | Literal["auto"] = "auto",
) -> JobTable | None:
    """The output folder's table to resume, or None when the caller starts a new one (with
    :func:`empty_folder`, once its inputs are checked); the module docstring's rules. It writes nothing.

    ``resume``: True (``--resume``) requires a table of the same spec; False refuses a non-empty folder unless
    ``overwrite``; ``"auto"`` resumes a table of the same spec. ``what`` names the folder in messages
    (``"sweep folder"``).
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"{out}: exists and is not a directory")
    path = out / table_name
    if resume is True:
        if not out.is_dir():
            raise ConfigError(f"--resume: {out} is not a {what} (it does not exist)")
        if not path.is_file():
            raise ConfigError(f"--resume: {path} not found (is {out} a jaxmec {what}?)")
    if overwrite or not out.is_dir() or not any(out.iterdir()):
        return None
    if resume is False:
        raise ConfigError(
            f"{out}: {what} exists and is not empty; pass --overwrite to replace it or --resume to continue it"
        )
    if not path.is_file():
        raise ConfigError(
            f"{out}: exists, is not empty and holds no {what} (no {table_name}); choose another folder or pass "
            f"--overwrite"
        )
    table = JobTable.load(path, what)
    diff = spec_difference(table.spec, spec)
    if diff:
        raise ConfigError(
            f"{out}: holds a {what} of another spec (differs in {', '.join(diff)}); a resume continues the saved "
            f"one unchanged: choose another folder, or pass --overwrite to start over"
        )
    return table


def empty_folder(out: Path) -> None:
    """``out`` as an empty folder (its contents removed; refused while a command holds its lock)."""
    if out.is_dir() and any(out.iterdir()):
        if (out / rundir.LOCK_NAME).exists():
            with rundir.run_lock(out):  # refuses if a command runs there
                pass
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)


class Executor(Protocol):
    """Runs tasks, handing each result to ``record`` in this process; True if interrupted."""

    def run(self, tasks: Sequence[Task], record: Record) -> bool: ...


class InlineExecutor:
    """The tasks one after another in this process (progress bars and live log lines possible)."""

    def run(self, tasks: Sequence[Task], record: Record) -> bool:
        for task in tasks:
            if not record(task, task.fn(*task.args, **task.kwargs)):
                return True
        return False


class PoolExecutor:
    """The tasks in ``workers`` spawned processes, each on one CPU device.

    W single-device jobs keep W cores as busy as one job sharded over W host devices, and one job's compile
    (one core) overlaps another's training (docs/reproduce.md). Workers are spawned on demand and inherit
    ``XLA_FLAGS`` asking for one host device, set while the pool lives (this process runs no XLA meanwhile).
    Ctrl-C reaches the workers too: their running jobs write a checkpoint and return, and are recorded.
    """

    def __init__(self, workers: int, what: str = "job", log: Callable[[str], None] | None = None) -> None:
        self.workers = workers
        self.what = what
        self.log = log or (lambda s: print(s, file=sys.stderr))

    def run(self, tasks: Sequence[Task], record: Record) -> bool:
        saved = os.environ.get("XLA_FLAGS")
        os.environ["XLA_FLAGS"] = ray_backend.host_device_flags(saved or "", 1)
        try:
            return self._run(tasks, record)
        finally:
            if saved is None:
                os.environ.pop("XLA_FLAGS", None)
            else:
                os.environ["XLA_FLAGS"] = saved

    def _run(self, tasks: Sequence[Task], record: Record) -> bool:
        interrupted = False
        with ProcessPoolExecutor(max_workers=self.workers, mp_context=multiprocessing.get_context("spawn")) as pool:
            futures = {pool.submit(t.fn, *t.args, **t.kwargs): t for t in tasks}
            self.log(f"jaxmec: {len(tasks)} {self.what}(s) queued on {self.workers} workers, in the given order")
            try:
                for fut in as_completed(futures):
                    interrupted |= not record(futures[fut], fut.result())
            except KeyboardInterrupt:  # the workers got the signal too: let them write their checkpoints
                interrupted = True
                for fut in futures:
                    fut.cancel()
                for fut, task in futures.items():
                    if fut.cancelled():
                        continue
                    try:
                        record(task, fut.result())
                    except Exception:  # noqa: BLE001 - a job that failed while stopping stays as it was
                        pass
        return interrupted


class RayExecutor:
    """One Ray task per task (:func:`~jaxmec.experiment.ray_backend.run_tasks`: longest first as given, a task
    whose node dies retried from its checkpoints, Ctrl-C cancelling the queued ones)."""

    def __init__(self, ray_address: str | None, what: str = "job", log: Callable[[str], None] | None = None) -> None:
        self.ray_address = ray_address
        self.what = what
        self.log = log

    def run(self, tasks: Sequence[Task], record: Record) -> bool:
        stopped: list[str] = []

        def on_result(task: Task, result: Any) -> None:
            if not record(task, result):
                stopped.append(task.name)

        outcome = ray_backend.run_tasks(tasks, on_result, self.ray_address, what=self.what, log=self.log)
        return outcome.interrupted or bool(stopped)


def make_executor(
    backend: str, workers: int, ray_address: str | None, what: str, log: Callable[[str], None] | None = None
) -> Executor:
    """The executor of ``--backend`` / ``--workers`` / ``--ray-address`` (checked with
    :func:`~jaxmec.experiment.ray_backend.check_backend`)."""
    ray_backend.check_backend(backend, ray_address, workers)
    if backend == "ray":
        return RayExecutor(ray_address, what, log)
    return PoolExecutor(workers, what, log) if workers > 1 else InlineExecutor()
