"""The sweep driver: output folder, job file, the group job list, evaluation, results tables."""

from __future__ import annotations

import csv
import io
import json
import math
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError, JaxmecError
from jaxmec.experiment import orchestration, rundir, trackers
from jaxmec.experiment.files import atomic_write_text
from jaxmec.experiment.orchestration import FINISHED, JobTable, keep_status
from jaxmec.experiment.ray_backend import Task
from jaxmec.experiment.sweep.evaluate import RESULT_METRICS
from jaxmec.experiment.sweep.remote import run_group
from jaxmec.experiment.sweep.spec import SweepSpec, format_plan, load_spec, warnings
from jaxmec.experiment.sweep.train import validate

#: The job file: the spec, and the status of every group and cell.
JOB_FILE: str = "sweep.json"


class JobFile(JobTable):
    """``OUT/sweep.json``, the sweep's job table (`jaxmec.experiment.orchestration.JobTable`): the spec, the groups
    and the cells, each cell with a status of `jaxmec.experiment.orchestration.STATUSES`."""

    @classmethod
    def new(cls, path: Path, spec: SweepSpec) -> JobFile:
        """A new job file for ``spec``, every group and cell pending (written at once)."""
        groups = [
            {"id": g.id, "cells": [c.id for c in g.cells], "status": "pending", "varied": g.varying()}
            for g in spec.groups
        ]
        cells: list[dict[str, Any]] = [
            {"id": c.id, "dir": c.dirname, "group": g.id, "values": c.values, "status": "pending"}
            for g in spec.groups
            for c in g.cells
        ]
        cells.sort(key=lambda c: c["id"])
        table = cls(path, {"version": cls.VERSION, "config_file": str(spec.path), "spec": spec.to_json()})
        table.data.update(groups=groups, cells=cells)
        table.save()
        return table

    @classmethod
    def of(cls, table: JobTable) -> JobFile:
        """``table`` as a sweep's job file; JaxmecError if it lacks the groups and cells."""
        if not {"groups", "cells"} <= set(table.data):
            raise JaxmecError(f"{table.path}: not a jaxmec sweep job file")
        return cls(table.path, table.data)

    def cell(self, cell_id: str) -> dict[str, Any]:
        return next(c for c in self.data["cells"] if c["id"] == cell_id)

    def group(self, group_id: str) -> dict[str, Any]:
        return next(g for g in self.data["groups"] if g["id"] == group_id)


# ----------------------------------------------------------------------------- results
def _fmt(x: Any, nd: int = 3) -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return f"{x:.{nd}f}" if isinstance(x, float) else str(x)


def result_rows(jobs: JobFile) -> list[dict[str, Any]]:
    """One flat row per cell: swept values, status, final training MOS, eval metrics with CI, times."""
    keys = list(jobs.data["spec"]["grid"])
    rows = []
    for c in jobs.data["cells"]:
        g = jobs.group(c["group"])
        row: dict[str, Any] = {"cell": c["id"], "group": c["group"]}
        row.update({k: c["values"][k] for k in keys})
        row["status"] = c["status"]
        row["final_train_mos"] = c.get("final_train_mos")
        ev = c.get("eval") or {}
        for m in RESULT_METRICS:
            row[f"eval_{m}"] = (ev.get(m) or {}).get("mean")
            row[f"eval_{m}_ci95"] = (ev.get(m) or {}).get("ci95")
        row["eval_seeds"] = (ev.get("mean_mos") or {}).get("n")
        row["group_cells"] = len(g["cells"])
        row["train_wall_time_s"] = g.get("wall_time_s")
        row["eval_time_s"] = c.get("eval_time_s")
        row["dir"] = c["dir"]
        rows.append(row)
    return rows


def write_results(out: Path, jobs: JobFile) -> tuple[Path, Path]:
    """``OUT/results.csv`` and ``OUT/results.md`` from the job file (atomically)."""
    rows = result_rows(jobs)
    keys = list(jobs.data["spec"]["grid"])
    buf = io.StringIO()
    cols = list(rows[0]) if rows else ["cell"]
    w = csv.DictWriter(buf, fieldnames=cols)
    w.writeheader()
    for r in rows:
        w.writerow(
            {k: ("" if v is None else (json.dumps(v) if isinstance(v, list | dict) else v)) for k, v in r.items()}
        )
    atomic_write_text(out / "results.csv", buf.getvalue())

    ci = lambda r, m: (
        f"{_fmt(r[f'eval_{m}'])} ± {_fmt(r[f'eval_{m}_ci95'])}"  # noqa: E731
        if r[f"eval_{m}"] is not None
        else "-"
    )
    head = [
        "cell",
        "group",
        *keys,
        "status",
        "final train MOS",
        "eval MOS (deterministic)",
        "offloading rate",
        "UAVs offloading",
        "seeds",
        "train wall s (group)",
        "eval s (group)",
    ]
    lines = [
        f"# Sweep results: {jobs.data['config_file']}",
        "",
        "Eval: the trained policy, deterministic, on the held-out trace seeds; mean ± 95% CI (Student t) "
        "across training seeds. Wall times are those of the cell's group (one compiled training "
        "program and one evaluation program for all its cells).",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "|".join("---" for _ in head) + "|",
    ]
    for r in rows:
        vals = [
            r["cell"],
            r["group"],
            *(json.dumps(r[k]) if not isinstance(r[k], str) else r[k] for k in keys),
            r["status"],
            _fmt(r["final_train_mos"]),
            ci(r, "mean_mos"),
            ci(r, "offloading_rate"),
            ci(r, "uavs_offloading"),
            _fmt(r["eval_seeds"]),
            _fmt(r["train_wall_time_s"], 1),
            _fmt(r["eval_time_s"], 1),
        ]
        lines.append("| " + " | ".join(str(v) for v in vals) + " |")
    atomic_write_text(out / "results.md", "\n".join(lines) + "\n")
    return out / "results.csv", out / "results.md"


# ----------------------------------------------------------------------------- driver
def run_sweep(
    config: str | Path,
    out: str | Path,
    overwrite: bool = False,
    resume: bool = False,
    dry_run: bool = False,
    evaluate: bool = True,
    progress: bool = True,
    memory_limit: str | int | None = None,
    log: Callable[[str], None] | None = None,
    backend: str = "local",
    ray_address: str | None = None,
    logger: str = "none",
    workers: int = 1,
) -> dict[str, Any]:
    """Run (or continue) a sweep; returns ``{"out", "cells", "trained", "skipped", "failed", ...}``.

    Everything is validated (every cell's config, env parameters, model and memory estimate)
    before anything is written or compiled. ``dry_run``: validate, print the plan, write nothing.
    Every group with work left is one task of the executor (:mod:`jaxmec.experiment.orchestration`): in this
    process; with ``workers > 1`` in that many worker processes on one CPU device each, the groups with the most
    env slots first; with ``backend="ray"`` one Ray task each (:func:`~jaxmec.experiment.sweep.remote.run_group`
    every way). ``logger``: every cell's experiment tracker, in its run folder (:mod:`jaxmec.experiment.trackers`).
    """
    log = log or (lambda s: print(s, file=sys.stderr))
    out = Path(out)
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume: give at most one of them")
    if not isinstance(workers, int) or workers < 1:
        raise ConfigError(f"--workers: expected a positive integer, got {workers!r}")
    executor = orchestration.make_executor(backend, workers, ray_address, what="group", log=log)
    trackers.check_logger(logger)
    spec = load_spec(config)
    for w in warnings(spec):
        log(f"jaxmec sweep: warning: {w}")
    table = None
    if not dry_run:  # refuses to clobber; writes nothing
        table = orchestration.open_folder(out, spec.to_json(), JOB_FILE, "sweep folder", overwrite, resume)
    validate(spec, memory_limit)
    if dry_run:
        print(format_plan(spec))
        return {"out": str(out), "cells": len(spec.cells), "groups": len(spec.groups), "dry_run": True}
    jobs = JobFile.of(table) if table is not None else _start_fresh(out, spec, Path(config))
    summary: dict[str, Any] = {
        "out": str(out),
        "cells": len(spec.cells),
        "groups": len(spec.groups),
        "trained": [],
        "skipped": [],
        "evaluated": [],
        "failed": [],
    }
    live = {"progress": progress, "log": log, "banks": {}} if isinstance(executor, orchestration.InlineExecutor) else {}
    with rundir.run_lock(out):
        return _run_groups(spec, out, jobs, summary, evaluate, executor, log, logger, live)


def _start_fresh(out: Path, spec: SweepSpec, config: Path) -> JobFile:
    """An empty sweep folder (a finished or stale one removed; refused while a sweep runs there) with a new
    job file and a copy of the sweep spec."""
    orchestration.empty_folder(out)
    jobs = JobFile.new(out / JOB_FILE, spec)
    atomic_write_text(out / "sweep.toml", config.read_text())
    return jobs


def _group_tasks(
    spec: SweepSpec,
    out: Path,
    jobs: JobFile,
    summary: dict[str, Any],
    evaluate: bool,
    log: Callable[[str], None],
    logger: str,
    live: dict[str, Any],
) -> tuple[list[Task], dict[str, Any], dict[str, str]]:
    """``(tasks, group by task name, previous status of each queued group)``: one task per group with work left
    (training, or only the evaluation of trained cells); the queued groups are marked running. ``live``: the
    inline executor's progress bar, log and trace-bank cache for `run_group` (empty for the other executors)."""
    tasks: list[Task] = []
    groups: dict[str, Any] = {}
    queued: dict[str, str] = {}
    for g in spec.groups:
        statuses = {c.id: jobs.cell(c.id)["status"] for c in g.cells}
        if all(s in FINISHED for s in statuses.values()):
            log(f"jaxmec sweep: group {g.id}: skipped (finished: {', '.join(c.id for c in g.cells)})")
            summary["skipped"] += [c.id for c in g.cells]
            if not (evaluate and "trained" in statuses.values()):
                continue
        else:
            log(
                f"jaxmec sweep: group {g.id}: training {len(g.cells)} cell(s) in one program"
                + (f" (varied: {', '.join(g.varying())})" if g.varying() else "")
            )
            queued[g.id] = jobs.group(g.id)["status"]
            jobs.group(g.id)["status"] = "running"
        groups[f"group {g.id}"] = g
        args = (spec, g.id, out.absolute(), statuses, FINISHED, evaluate, {"logger": logger})  # absolute: for any cwd
        tasks.append(Task(f"group {g.id}", run_group, args, kwargs=live))
    jobs.save()
    if not live:  # several at once: the groups with the most work first, so that none is left alone at the end
        tasks.sort(key=lambda t: -group_cost(groups[t.name]))
    return tasks, groups, queued


def group_cost(g: Any) -> float:
    """Relative training cost of group ``g`` (for scheduling only): its cells' seeds x env slots x (N + 2.5), the
    per-slot cost of a PPO learner (the per-agent network plus the env; `jaxmec.experiment.reproduce.jobs.job_cost`)."""
    return float(sum(c.cfg.num_seeds * c.cfg.total_steps * (c.cfg.num_uavs + 2.5) for c in g.cells))


def _record_group(
    jobs: JobFile, g: Any, res: dict[str, Any], summary: dict[str, Any], log: Callable[[str], None]
) -> bool:
    """Apply a group task's result to the job file (the cells' updates in order, the group's training result, its
    evaluations) and save it; False when the group was interrupted."""
    for line in res["log"]:
        log(line)
    for cid, info in res["cells"]:
        if not keep_status(jobs.cell(cid)["status"], info["status"]):
            jobs.cell(cid).update(info)
    r = res["train"]
    go_on = True
    if r is not None:
        jobs.group(g.id).update(
            status=r["status"], wall_time_s=r["wall_time_s"], updates=r["updates"], chunk_traces=r["traces"]
        )
        if r["status"] == "interrupted":
            go_on = False
            for c in g.cells:
                if jobs.cell(c.id)["status"] not in FINISHED:
                    jobs.cell(c.id)["status"] = "interrupted"
        else:
            summary["trained"] += [c.id for c in g.cells]
    for cid, ev in res["eval"].items():
        jobs.cell(cid).update(eval=ev, eval_time_s=res["eval_time_s"], status="done")
        summary["evaluated"].append(cid)
    jobs.save()
    if res["eval"]:
        mos = ", ".join(f"{cid} {ev['mean_mos']['mean']:.3f}" for cid, ev in sorted(res["eval"].items()))
        log(
            f"jaxmec sweep: group {g.id}: evaluated {len(res['eval'])} cell(s) in {res['eval_time_s']:.1f} s: "
            f"eval MOS {mos}"
        )
    return go_on


def _run_groups(
    spec: SweepSpec,
    out: Path,
    jobs: JobFile,
    summary: dict[str, Any],
    evaluate: bool,
    executor: orchestration.Executor,
    log: Callable[[str], None],
    logger: str,
    live: dict[str, Any],
) -> dict[str, Any]:
    """Every group with work left as one task of ``executor``; each result is applied to ``sweep.json`` as it
    returns (`_record_group`), then the results tables are written."""
    tasks, groups, queued = _group_tasks(spec, out, jobs, summary, evaluate, log, logger, live)
    stopped: list[dict[str, Any]] = []

    def record(task: Task, res: dict[str, Any]) -> bool:
        g = groups[task.name]
        if res["train"] is not None:
            queued.pop(g.id, None)
        go_on = _record_group(jobs, g, res, summary, log)
        if not go_on:
            stopped.append(res["train"])
        return go_on

    try:
        interrupted = executor.run(tasks, record)
    finally:
        for gid, status in queued.items():  # never came back (Ctrl-C before it started, or it failed)
            jobs.group(gid)["status"] = status
        summary["failed"] = [c["id"] for c in jobs.data["cells"] if c["status"] == "failed"]
        jobs.save()
        csv_path, md_path = write_results(out, jobs)
    if interrupted:
        first = stopped[0] if stopped else {"signal_name": "SIGINT", "signal": int(signal.SIGINT)}
        summary.update(interrupted=first["signal_name"], signal=first["signal"])
        return summary
    log(f"jaxmec sweep: wrote {csv_path} and {md_path}")
    return summary
