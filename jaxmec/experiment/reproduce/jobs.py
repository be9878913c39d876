"""Run a reproduction's job list, resumably.

Layout of ``OUT``::

    OUT/profile.json          the profile (a resume must find the same one)
    OUT/jobs.json             one entry per job: status (pending | trained | done), its cases, timings
    OUT/runs/<job>/           a normal jaxmec run folder (config.json, metrics, checkpoints, eval.json)

A job is *done* once its ``eval.json`` is written; done jobs are never recomputed. A job
whose training stopped part-way (SIGKILL, SIGINT, power loss) continues from its last
checkpoint through ``jaxmec.experiment.train.train(resume=True)``, which loses at most one checkpoint
interval and gives the same numbers as an uninterrupted run (docs/reliability.md).
Every file here is written atomically.
"""

from __future__ import annotations

import json
import multiprocessing
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError
from jaxmec.experiment import ray_backend, rundir, trackers
from jaxmec.experiment.config import train_config
from jaxmec.experiment.evaluate import evaluate_run
from jaxmec.experiment.files import write_json
from jaxmec.experiment.reproduce.profiles import Job, Profile, make_jobs, map_tag
from jaxmec.experiment.train import train

STATUSES = ("pending", "trained", "done")


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: unreadable ({exc}); delete it or rerun with --overwrite") from exc


def prepare_out(out: Path, profile: Profile, overwrite: bool) -> dict[str, Any]:
    """Check/create ``out`` and return the job table (``{name: entry}``); nothing is clobbered.

    A directory that holds a reproduction of the same profile is resumed; one with another
    profile, or any other non-empty directory, is refused unless ``overwrite``.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out}: exists and is not a directory")
    prof_file = out / "profile.json"
    if out.is_dir() and any(out.iterdir()) and not overwrite:
        if not prof_file.exists():
            raise ConfigError(
                f"--out {out}: exists, is not empty and holds no reproduction (no profile.json); "
                f"choose another directory or pass --overwrite"
            )
        saved = _read_json(prof_file)
        if saved != profile.to_json():
            diff = sorted(k for k in set(saved) | set(profile.to_json()) if saved.get(k) != profile.to_json().get(k))
            raise ConfigError(
                f"--out {out}: holds a reproduction with other settings (profile {saved.get('name')!r}; "
                f"differs in {', '.join(diff)}); choose another directory or pass --overwrite"
            )
    elif out.is_dir() and overwrite:
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    write_json(prof_file, profile.to_json())
    table_file = out / "jobs.json"
    table = _read_json(table_file)["jobs"] if table_file.exists() else {}
    for job in make_jobs(profile):
        entry = table.get(job.name)
        if entry is None or entry.get("status") not in STATUSES:
            table[job.name] = {
                "status": "pending",
                "kind": job.kind,
                "cases": list(job.cases),
                "references": job.references,
                "train_s": None,
                "eval_s": None,
            }
    save_table(out, table)
    return table


def save_table(out: Path, table: dict[str, Any]) -> None:
    """Write ``OUT/jobs.json`` atomically."""
    write_json(Path(out) / "jobs.json", {"jobs": table})


def run_dir(out: Path, job: Job) -> Path:
    """The job's run folder."""
    return Path(out) / "runs" / job.name


def _train(job: Job, rdir: Path, progress: bool, logger: str = "none") -> dict[str, Any]:
    cfg = train_config(job.config)
    info = rdir / "run.json"
    if info.exists():
        status = _read_json(info).get("status")
        if status == "finished":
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


def base_name(job: Job) -> str:
    """The job's name without its case (``grid10-magcdrl-n10-mos``): the same training in every case."""
    return job.name.rsplit("-", 1)[0]


def _like_eval(measured: dict[str, Any], refs: set[str], job: Job, fallback: float) -> float:
    """Mean ``eval_s`` of the measured jobs that match ``job`` in evaluating the references or not: of the same
    map and algorithm, else of the same algorithm (names ``MAP-ALGO-nN-...``), else ``fallback``."""
    same_map = f"{map_tag(job.map)}-{job.algo}-n"
    for keep in (lambda n: n.startswith(same_map), lambda n: f"-{job.algo}-n" in n):
        like = [e.get("eval_s") or 0.0 for n, e in measured.items() if (n in refs) == job.references and keep(n)]
        if like:
            return sum(like) / len(like)
    return fallback


def estimate_seconds(
    jobs: list[Job], measured: dict[str, Any], workers: int = 1, refs: set[str] | None = None
) -> dict[str, Any]:
    """Estimated wall time of ``jobs`` from a finished reproduction's ``jobs.json`` entries ``measured``.

    A job's training costs the measured ``train_s`` of its counterpart: the entry of the same name, else of
    the same name without its case (:func:`base_name`: the same training in another case, or in a reproduction
    from before the cases). Its evaluation costs the counterpart's ``eval_s`` when both evaluate the references
    or neither does, else the mean ``eval_s`` of the measured jobs of the same map and algorithm (else the same
    algorithm) that match the job in that (the references are most of an evaluation, :func:`_like_eval`).
    ``refs``: the names of the measured jobs that evaluated the references (default: the entries'
    ``references`` flag). With ``W`` workers the wall time is ``sum / W`` (longest first, many more jobs than
    workers). Returns ``{"job_s", "wall_s", "missing"}``.
    """
    refs = {n for n, e in measured.items() if e.get("references")} if refs is None else refs
    keyed: dict[str, str] = {}
    for name in measured:
        keyed.setdefault(name, name)
        keyed.setdefault(name.rsplit("-", 1)[0], name)
    total, missing = 0.0, []
    for job in jobs:
        src = keyed.get(job.name) or keyed.get(base_name(job))
        if src is None:
            missing.append(job.name)
            continue
        entry = measured[src]
        total += entry.get("train_s") or 0.0
        if (src in refs) == job.references:
            total += entry.get("eval_s") or 0.0
            continue
        total += _like_eval(measured, refs, job, entry.get("eval_s") or 0.0)
    return {"job_s": total, "wall_s": total / workers, "missing": missing}


def one_device_flags(flags: str) -> str:
    """``XLA_FLAGS`` with the host-device count set to 1 (other flags kept)."""
    kept = [f for f in flags.split() if not f.startswith("--xla_force_host_platform_device_count")]
    return " ".join([*kept, "--xla_force_host_platform_device_count=1"])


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

    ``workers > 1`` runs that many jobs at once in worker processes (``spawn``), longest jobs
    first, each on one CPU device: one job's compile and evaluation (mostly one core) overlap
    another's training, and two single-device jobs use 2 cores as well as one job sharded over
    2 host devices does (docs/reproduce.md). ``backend="ray"`` runs each job as a Ray task instead
    (the same :func:`run_job`, one CPU device and one Ray CPU each, longest first; on the cluster at
    ``ray_address`` or ``$RAY_ADDRESS``, else a local instance): :mod:`jaxmec.experiment.ray_backend`.
    ``logger``: each job's experiment tracker, in its run folder (not part of ``profile.json``).
    """
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers: expected a positive integer, got {workers!r}")
    ray_backend.check_backend(backend, ray_address, workers)
    trackers.check_logger(logger)
    out = Path(out)
    table = prepare_out(out, profile, overwrite)
    jobs = make_jobs(profile)
    t_start = time.perf_counter()
    todo = []
    for i, job in enumerate(jobs, 1):
        entry = table[job.name]
        if entry["status"] == "done" and (run_dir(out, job) / "eval.json").exists():
            continue
        if entry["status"] == "done":  # eval.json lost: evaluate again
            entry["status"] = "trained"
        todo.append((i, job))
    if workers > 1 or backend == "ray":
        # Longest jobs first, so that no worker is left with one long job at the end.
        todo.sort(key=lambda ij: -job_cost(ij[1]))

    def announce(i: int, job: Job) -> None:
        print(
            f"jaxmec reproduce [{i}/{len(jobs)}] {job.name}: {table[job.name]['status']} -> done "
            f"({profile.num_seeds} seeds, {profile.episodes_of(job.algo)} episodes each)",
            file=sys.stderr,
        )

    interrupted = False
    args = (profile.eval_episodes, progress and workers == 1 and backend == "local", profile.eval_sampled, logger)
    if backend == "ray":
        interrupted = _run_ray(todo, out, table, args, ray_address)
    elif workers == 1:
        for i, job in todo:
            announce(i, job)
            table[job.name], finished = run_job(out, job, table[job.name], *args)
            save_table(out, table)
            if not finished:
                interrupted = True
                break
    else:
        saved_flags = os.environ.get("XLA_FLAGS")
        # Each worker runs its job on one CPU device: W single-device jobs keep the cores as busy as
        # one job sharded over W host devices, and one job's compile (one core) overlaps another's
        # training (docs/reproduce.md). Workers are spawned on demand and inherit this environment,
        # so it stays set while the pool lives (this process runs no XLA meanwhile).
        os.environ["XLA_FLAGS"] = one_device_flags(saved_flags or "")
        try:
            interrupted = _run_pool(workers, todo, out, table, args)
        finally:
            if saved_flags is None:
                os.environ.pop("XLA_FLAGS", None)
            else:
                os.environ["XLA_FLAGS"] = saved_flags
    done = sum(1 for j in jobs if table[j.name]["status"] == "done")
    return {"done": done, "total": len(jobs), "interrupted": interrupted, "wall_s": time.perf_counter() - t_start}


def _run_pool(workers: int, todo: list[tuple[int, Job]], out: Path, table: dict[str, Any], args: tuple) -> bool:
    """Run ``todo`` in ``workers`` spawned processes, recording each entry as it finishes; True if interrupted."""
    interrupted = False
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = {}
        for _, job in todo:
            futures[pool.submit(run_job, out, job, table[job.name], *args)] = job
        print(f"jaxmec reproduce: {len(todo)} jobs queued on {workers} workers, longest first", file=sys.stderr)
        try:
            for k, fut in enumerate(as_completed(futures), 1):
                job = futures[fut]
                table[job.name], finished = fut.result()
                save_table(out, table)
                interrupted |= not finished
                e = table[job.name]
                print(
                    f"jaxmec reproduce: {k}/{len(todo)} {job.name}: {e['status']} (training "
                    f"{e.get('train_s') or 0:.0f} s, evaluation {e.get('eval_s') or 0:.0f} s)",
                    file=sys.stderr,
                )
        except KeyboardInterrupt:  # the workers got the signal too: let them write their checkpoints
            interrupted = True
            for fut in futures:
                fut.cancel()
            for fut, job in futures.items():
                if not fut.cancelled():
                    try:
                        table[job.name], _ = fut.result()
                    except Exception:  # noqa: BLE001 - a job that failed while stopping stays pending
                        pass
            save_table(out, table)
    return interrupted


def _run_ray(
    todo: list[tuple[int, Job]], out: Path, table: dict[str, Any], args: tuple, ray_address: str | None
) -> bool:
    """``--backend ray``: each job of ``todo`` is one Ray task running :func:`run_job` with ``args``, on one CPU
    device; each entry is recorded in ``jobs.json`` as its task returns. True if interrupted (Ctrl-C, or a
    job stopped by a signal: it continues from its checkpoint on the next call)."""
    stopped: list[str] = []
    recorded: list[str] = []
    where = out.absolute()  # the workers' working directory may be another
    tasks = [ray_backend.Task(job.name, run_job, (where, job, table[job.name], *args)) for _, job in todo]

    def record(task: ray_backend.Task, result: tuple[dict[str, Any], bool]) -> None:
        table[task.name], finished = result
        save_table(out, table)
        recorded.append(task.name)
        if not finished:
            stopped.append(task.name)
        e = table[task.name]
        state = e["status"] if finished else "stopped (it continues from its checkpoint)"
        print(
            f"jaxmec reproduce: {len(recorded)}/{len(todo)} {task.name}: {state} (training "
            f"{e.get('train_s') or 0:.0f} s, evaluation {e.get('eval_s') or 0:.0f} s)",
            file=sys.stderr,
        )

    try:
        outcome = ray_backend.run_tasks(tasks, record, ray_address, what="job")
    finally:
        save_table(out, table)  # an entry whose saving a Ctrl-C cut short
    return outcome.interrupted or bool(stopped)
