"""Run a reproduction's job list, resumably, through the one orchestration (:mod:`jaxmec.experiment.orchestration`).

Layout of ``OUT``::

    OUT/jobs.json             the job table: the profile (``spec``; a resume must find the same one) and one
                              entry per job: status (pending | trained | done), its cases, timings
    OUT/runs/<job>/           a normal jaxmec run folder (config.json, metrics, checkpoints, eval.json)

A job is *done* once its ``eval.json`` is written; done jobs are never recomputed. A job
whose training stopped part-way (SIGKILL, SIGINT, power loss) continues from its last
checkpoint through ``jaxmec.experiment.train.train(resume=True)``, which loses at most one checkpoint
interval and gives the same numbers as an uninterrupted run (docs/reliability.md).
Every file here is written atomically.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError
from jaxmec.experiment import orchestration, rundir, trackers
from jaxmec.experiment.config import train_config
from jaxmec.experiment.evaluate import evaluate_run
from jaxmec.experiment.files import read_json, write_json
from jaxmec.experiment.orchestration import JobTable
from jaxmec.experiment.ray_backend import Task
from jaxmec.experiment.reproduce.profiles import Job, Profile, make_jobs
from jaxmec.experiment.train import train

#: The job table's file in ``OUT``.
TABLE_FILE: str = "jobs.json"
#: The statuses a reproduction job takes (of `jaxmec.experiment.orchestration.STATUSES`).
STATUSES: tuple[str, ...] = ("pending", "trained", "done")


def _read_json(path: Path) -> Any:
    return read_json(path, "reproduction folder", fix="delete it or rerun with --overwrite")


def new_entry(job: Job) -> dict[str, Any]:
    """A pending job's entry in the table."""
    return {
        "status": "pending",
        "kind": job.kind,
        "cases": list(job.cases),
        "references": job.references,
        "train_s": None,
        "eval_s": None,
    }


def prepare_out(out: Path, profile: Profile, overwrite: bool) -> JobTable:
    """Check/create ``out`` and return its job table (``table.data["jobs"]``: ``{name: entry}``); nothing is
    clobbered: a folder that holds a reproduction of the same profile is resumed; one with another profile, or
    any other non-empty folder, is refused unless ``overwrite`` (:func:`~jaxmec.experiment.orchestration.open_folder`).
    """
    out = Path(out)
    spec = profile.to_json()
    table = orchestration.open_folder(out, spec, TABLE_FILE, "reproduction", overwrite=overwrite, resume="auto")
    if table is None:
        orchestration.empty_folder(out)
        table = JobTable.create(out / TABLE_FILE, spec, jobs={})
    jobs = table.data["jobs"]
    for job in make_jobs(profile):
        entry = jobs.get(job.name)
        if entry is None or entry.get("status") not in STATUSES:
            jobs[job.name] = new_entry(job)
    table.save()
    return table


def read_table(out: Path) -> dict[str, Any]:
    """The ``{name: entry}`` of a reproduction folder's job table."""
    data = _read_json(Path(out) / TABLE_FILE)
    if not isinstance(data, dict) or not isinstance(data.get("jobs"), dict):
        raise ConfigError(f"{Path(out) / TABLE_FILE}: not a reproduction's job table (no jobs)")
    return data["jobs"]


def run_dir(out: Path, job: Job) -> Path:
    """The job's run folder."""
    return Path(out) / "runs" / job.name


def _train(job: Job, rdir: Path, progress: bool, logger: str = "none") -> dict[str, Any]:
    cfg = train_config(job.config)
    if rundir.read_run_info(rdir).get("status") == "finished":
        return {"status": "finished"}
    resume = bool(rdir.is_dir() and rundir.checkpoint_steps(rdir))
    if resume:
        print(f"jaxmec reproduce: {job.name}: resuming from its last checkpoint", file=sys.stderr)
    return train(cfg, rdir, resume=resume, overwrite=not resume, progress=progress, logger=logger)


def run_job(
    out: Path,
    job: Job,
    entry: dict[str, Any],
    eval_episodes: int,
    progress: bool,
    sampled: bool = True,
    logger: str = "none",
) -> tuple[dict[str, Any], bool]:
    """Train (or continue) and evaluate one job; returns ``(updated entry, finished)``.

    It writes only inside the job's run folder (so it can run in a worker process); the
    caller records the entry in ``jobs.json``. ``finished`` is False when a signal stopped
    the training (a checkpoint was written; the next call continues from it). ``logger``: the
    experiment tracker of the training (:mod:`jaxmec.experiment.trackers`); the evaluation is
    logged to the trackers the run folder has logged to.
    """
    entry = dict(entry)
    print(f"jaxmec reproduce: {job.name}: {entry['status']} -> done", file=sys.stderr)
    rdir = run_dir(out, job)
    rdir.parent.mkdir(parents=True, exist_ok=True)
    if entry["status"] == "pending":
        t0 = time.perf_counter()
        summary = _train(job, rdir, progress, logger)
        entry["train_s"] = (entry.get("train_s") or 0.0) + time.perf_counter() - t0
        if summary.get("interrupted"):
            return entry, False
        entry["status"] = "trained"
    if entry["status"] == "trained":
        t0 = time.perf_counter()
        res = evaluate_run(
            rdir, episodes=eval_episodes, references=job.references, oracle_rows=job.references, sampled=sampled
        )
        write_json(rdir / "eval.json", res)
        trackers.log_eval_to_run(rdir, res)
        entry["eval_s"] = time.perf_counter() - t0
        entry["status"] = "done"
    return entry, True


def job_cost(job: Job) -> float:
    """Relative training cost of a job (for scheduling only): per env slot, PPO learners cost ~ N + 2.5
    (the per-agent network plus the env), Q-learning about a fifth of that; times the job's slots. The
    ``paper`` profile's job wall times roughly follow it (docs/results.md)."""
    per_slot = (0.2 if job.algo == "qlearning" else 1.0) * (job.num_uavs + 2.5)
    return per_slot * job.config["total_steps"] / 500_000


def run_all(
    profile: Profile,
    out: str | Path,
    overwrite: bool = False,
    progress: bool = True,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    logger: str = "none",
) -> dict[str, Any]:
    """Run every job of ``profile`` not yet done in ``out``; returns ``{"done", "total", "interrupted", "wall_s"}``.

    The jobs go to the executor of ``workers`` / ``backend`` (:func:`~jaxmec.experiment.orchestration.make_executor`):
    this process, ``workers > 1`` spawned worker processes each on one CPU device (one job's compile and
    evaluation, mostly one core, overlap another's training: docs/reproduce.md), or Ray tasks (one CPU device and
    one Ray CPU each, on the cluster at ``ray_address`` or ``$RAY_ADDRESS``, else a local instance); longest jobs
    first unless inline. ``logger``: each job's experiment tracker, in its run folder (not part of the spec).
    """
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers: expected a positive integer, got {workers!r}")
    executor = orchestration.make_executor(backend, ray_address=ray_address, workers=workers, what="job")
    trackers.check_logger(logger)
    out = Path(out)
    table = prepare_out(out, profile, overwrite)
    jobs = make_jobs(profile)
    entries = table.data["jobs"]
    t_start = time.perf_counter()
    todo = [(i, job) for i, job in enumerate(jobs, 1) if not _is_done(out, job, entries[job.name])]
    inline = isinstance(executor, orchestration.InlineExecutor)
    if not inline:  # longest jobs first, so that no worker is left with one long job at the end
        todo.sort(key=lambda ij: -job_cost(ij[1]))
    args = (profile.eval_episodes, progress and inline, profile.eval_sampled, logger)
    where = out.absolute()  # a worker's working directory may be another
    index = {job.name: i for i, job in todo}
    tasks = [Task(job.name, run_job, (where, job, entries[job.name], *args)) for _, job in todo]
    recorded: list[str] = []

    def record(task: Task, result: tuple[dict[str, Any], bool]) -> bool:
        entries[task.name], finished = result
        table.save()
        recorded.append(task.name)
        e = entries[task.name]
        state = e["status"] if finished else "stopped (it continues from its checkpoint)"
        print(
            f"jaxmec reproduce [{index[task.name]}/{len(jobs)}] {task.name}: {state} (training "
            f"{e.get('train_s') or 0:.0f} s, evaluation {e.get('eval_s') or 0:.0f} s; {len(recorded)}/{len(todo)} "
            f"of this call)",
            file=sys.stderr,
        )
        return finished

    try:
        interrupted = executor.run(tasks, record)
    finally:
        table.save()  # an entry whose saving a Ctrl-C cut short
    done = sum(1 for j in jobs if entries[j.name]["status"] == "done")
    return {"done": done, "total": len(jobs), "interrupted": interrupted, "wall_s": time.perf_counter() - t_start}


def _is_done(out: Path, job: Job, entry: dict[str, Any]) -> bool:
    """Whether ``job`` is done; a done job whose ``eval.json`` was lost is set back to ``trained`` (it is
    evaluated again)."""
    if entry["status"] != "done":
        return False
    if (run_dir(out, job) / "eval.json").exists():
        return True
    entry["status"] = "trained"
    return False
