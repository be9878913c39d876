"""The sweep driver: output folder, job file, the group job list, evaluation, results tables."""

from __future__ import annotations

import csv
import io
import json
import math
import shutil
import signal
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError, JaxmecError
from jaxmec.experiment import ray_backend, rundir, trackers
from jaxmec.experiment.files import atomic_write_text
from jaxmec.experiment.sweep.evaluate import RESULT_METRICS, evaluate_group
from jaxmec.experiment.sweep.remote import keep_status, run_group
from jaxmec.experiment.sweep.spec import SweepSpec, format_plan, load_spec, warnings
from jaxmec.experiment.sweep.train import train_group, validate

#: The job file: the spec, and the status of every group and cell.
JOB_FILE: str = "sweep.json"
#: Cell statuses: ``pending`` -> ``trained`` -> ``done`` (evaluated); or ``failed`` / ``interrupted``.
FINISHED: tuple[str, ...] = ("trained", "done", "failed")


def _clean(x: Any) -> Any:
    """JSON-safe: non-finite floats -> None (recursively)."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    return x


class JobFile:
    """``OUT/sweep.json``, rewritten atomically after every change."""

    def __init__(self, path: Path, data: dict[str, Any]) -> None:
        self.path = path
        self.data = data

    @classmethod
    def new(cls, path: Path, spec: SweepSpec) -> JobFile:
        data = {
            "version": 1,
            "config_file": str(spec.path),
            "spec": spec.to_json(),
            "groups": [
                {"id": g.id, "cells": [c.id for c in g.cells], "status": "pending", "varied": g.varying()}
                for g in spec.groups
            ],
            "cells": [
                {"id": c.id, "dir": c.dirname, "group": g.id, "values": c.values, "status": "pending"}
                for g in spec.groups
                for c in g.cells
            ],
        }
        data["cells"].sort(key=lambda c: c["id"])
        return cls(path, data)

    @classmethod
    def load(cls, path: Path) -> JobFile:
        try:
            data = json.loads(path.read_text())
        except FileNotFoundError as exc:
            raise ConfigError(f"--resume: {path} not found (is {path.parent} a jaxmec sweep folder?)") from exc
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise JaxmecError(f"{path}: invalid JSON: {exc}") from exc
        if not isinstance(data, dict) or not {"spec", "groups", "cells"} <= set(data):
            raise JaxmecError(f"{path}: not a jaxmec sweep job file")
        return cls(path, data)

    def save(self) -> None:
        atomic_write_text(self.path, json.dumps(_clean(self.data), indent=2) + "\n")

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
def _prepare_out(out: Path, spec: SweepSpec, overwrite: bool, resume: bool) -> JobFile | None:
    """The existing job file (``--resume``), or None for a new sweep; refuses to clobber."""
    if out.exists() and not out.is_dir():
        raise JaxmecError(f"{out}: exists and is not a directory")
    if resume:
        if not out.is_dir():
            raise ConfigError(f"--resume: {out} is not a sweep folder (it does not exist)")
        jobs = JobFile.load(out / JOB_FILE)
        saved, now = jobs.data["spec"], spec.to_json()
        if saved != now:
            diff = sorted(
                f"{t}.{k}"
                for t in ("base", "grid", "sweep")
                for k in set(saved.get(t, {})) | set(now.get(t, {}))
                if saved.get(t, {}).get(k) != now.get(t, {}).get(k)
            )
            raise ConfigError(
                f"--resume: {spec.path} differs from the sweep saved in {out / JOB_FILE} in "
                f"{', '.join(diff) or 'its layout'}; resume continues the saved sweep unchanged "
                f"(use a new --out, or --overwrite to start over)"
            )
        return jobs
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise JaxmecError(
            f"{out}: sweep folder exists and is not empty; pass --overwrite to replace it or --resume to continue it"
        )
    return None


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
) -> dict[str, Any]:
    """Run (or continue) a sweep; returns ``{"out", "cells", "trained", "skipped", "failed", ...}``.

    Everything is validated (every cell's config, env parameters, model and memory estimate)
    before anything is written or compiled. ``dry_run``: validate, print the plan, write nothing.
    ``backend="ray"``: every group with work left is one Ray task (:func:`run_on_ray`).
    ``logger``: every cell's experiment tracker, in its run folder (:mod:`jaxmec.experiment.trackers`).
    """
    log = log or (lambda s: print(s, file=sys.stderr))
    out = Path(out)
    if overwrite and resume:
        raise ConfigError("--overwrite and --resume: give at most one of them")
    ray_backend.check_backend(backend, ray_address)
    trackers.check_logger(logger)
    spec = load_spec(config)
    for w in warnings(spec):
        log(f"jaxmec sweep: warning: {w}")
    jobs = None if dry_run else _prepare_out(out, spec, overwrite, resume)  # refuses to clobber; writes nothing
    validate(spec, memory_limit)
    if dry_run:
        print(format_plan(spec))
        return {"out": str(out), "cells": len(spec.cells), "groups": len(spec.groups), "dry_run": True}
    if jobs is None:
        if out.exists() and any(out.iterdir()):
            if (out / rundir.LOCK_NAME).exists():
                with rundir.run_lock(out):  # refuses if a sweep is running there
                    pass
            shutil.rmtree(out)
        out.mkdir(parents=True, exist_ok=True)
        jobs = JobFile.new(out / JOB_FILE, spec)
        jobs.save()
        atomic_write_text(out / "sweep.toml", Path(config).read_text())
    summary: dict[str, Any] = {
        "out": str(out),
        "cells": len(spec.cells),
        "groups": len(spec.groups),
        "trained": [],
        "skipped": [],
        "evaluated": [],
        "failed": [],
    }
    if backend == "ray":
        with rundir.run_lock(out):
            return run_on_ray(spec, out, jobs, summary, evaluate, ray_address, log, logger)
    banks: dict[str, Any] = {}
    with rundir.run_lock(out):
        for g in spec.groups:
            gj = jobs.group(g.id)
            if all(jobs.cell(c.id)["status"] in FINISHED for c in g.cells):
                log(f"jaxmec sweep: group {g.id}: skipped (finished: {', '.join(c.id for c in g.cells)})")
                summary["skipped"] += [c.id for c in g.cells]
                continue
            log(
                f"jaxmec sweep: group {g.id}: training {len(g.cells)} cell(s) in one program"
                + (f" (varied: {', '.join(g.varying())})" if g.varying() else "")
            )
            gj["status"] = "running"
            jobs.save()

            def on_cell(cell: Any, info: dict[str, Any]) -> None:
                cj = jobs.cell(cell.id)
                if cj["status"] in FINISHED and info["status"] == "trained":
                    return  # finished before (its checkpoint was final): keep its results
                cj.update(info)
                jobs.save()

            res = train_group(spec, g, out, on_cell, banks, progress=progress, log=log, logger=logger)
            gj.update(
                status=res["status"], wall_time_s=res["wall_time_s"], updates=res["updates"], chunk_traces=res["traces"]
            )
            jobs.save()
            if res["status"] == "interrupted":
                for c in g.cells:
                    if jobs.cell(c.id)["status"] not in FINISHED:
                        jobs.cell(c.id)["status"] = "interrupted"
                jobs.save()
                write_results(out, jobs)
                summary.update(interrupted=res["signal_name"], signal=res["signal"])
                return summary
            summary["trained"] += [c.id for c in g.cells]
        if evaluate:
            episodes, seed = spec.options["eval_episodes"], spec.options["eval_seed"]
            for g in spec.groups:
                todo = {c.id for c in g.cells if jobs.cell(c.id)["status"] == "trained"}
                if not todo:
                    continue
                t0 = time.perf_counter()
                sums = evaluate_group(spec, g, out, banks, episodes, seed, todo)
                dt = time.perf_counter() - t0
                for cid, ev in sums.items():
                    jobs.cell(cid).update(eval=ev, eval_time_s=dt, status="done")
                    summary["evaluated"].append(cid)
                jobs.save()
                log(
                    f"jaxmec sweep: group {g.id}: evaluated {len(sums)} cell(s) in {dt:.1f} s: eval MOS "
                    + ", ".join(f"{cid} {ev['mean_mos']['mean']:.3f}" for cid, ev in sorted(sums.items()))
                )
        summary["failed"] = [c["id"] for c in jobs.data["cells"] if c["status"] == "failed"]
        csv_path, md_path = write_results(out, jobs)
    log(f"jaxmec sweep: wrote {csv_path} and {md_path}")
    return summary


def run_on_ray(
    spec: SweepSpec,
    out: Path,
    jobs: JobFile,
    summary: dict[str, Any],
    evaluate: bool,
    ray_address: str | None,
    log: Callable[[str], None],
    logger: str = "none",
) -> dict[str, Any]:
    """``--backend ray``: each group with work left is one Ray task (:func:`~jaxmec.experiment.sweep.remote.run_group`:
    ``train_group``, then ``evaluate_group`` unless ``--no-eval``), all queued at once; each task's cell updates,
    group result and evaluations are applied to ``sweep.json`` as it returns, with the local driver's rules."""
    tasks, groups, queued = [], {}, {}
    for g in spec.groups:
        statuses = {c.id: jobs.cell(c.id)["status"] for c in g.cells}
        if all(s in FINISHED for s in statuses.values()):
            log(f"jaxmec sweep: group {g.id}: skipped (finished: {', '.join(c.id for c in g.cells)})")
            summary["skipped"] += [c.id for c in g.cells]
            if not (evaluate and "trained" in statuses.values()):
                continue
        else:
            log(
                f"jaxmec sweep: group {g.id}: training {len(g.cells)} cell(s) in one program, one Ray task"
                + (f" (varied: {', '.join(g.varying())})" if g.varying() else "")
            )
            queued[g.id] = jobs.group(g.id)["status"]
            jobs.group(g.id)["status"] = "running"
        groups[f"group {g.id}"] = g
        args = (spec, g.id, out.absolute(), statuses, FINISHED, evaluate, {"logger": logger})  # absolute: for any cwd
        tasks.append(ray_backend.Task(f"group {g.id}", run_group, args))
    jobs.save()
    stopped: list[dict[str, Any]] = []

    def record(task: ray_backend.Task, res: dict[str, Any]) -> None:
        g = groups[task.name]
        for line in res["log"]:
            log(line)
        for cid, info in res["cells"]:  # the local on_cell, in the same order
            if not keep_status(jobs.cell(cid)["status"], info, FINISHED):
                jobs.cell(cid).update(info)
        r = res["train"]
        if r is not None:
            queued.pop(g.id, None)
            jobs.group(g.id).update(
                status=r["status"], wall_time_s=r["wall_time_s"], updates=r["updates"], chunk_traces=r["traces"]
            )
            if r["status"] == "interrupted":
                stopped.append(r)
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

    try:
        outcome = ray_backend.run_tasks(tasks, record, ray_address, what="group", log=log)
    finally:
        for gid, status in queued.items():  # never came back (Ctrl-C before it started, or it failed)
            jobs.group(gid)["status"] = status
        summary["failed"] = [c["id"] for c in jobs.data["cells"] if c["status"] == "failed"]
        jobs.save()
        csv_path, md_path = write_results(out, jobs)
    if outcome.interrupted or stopped:
        first = stopped[0] if stopped else {"signal_name": "SIGINT", "signal": int(signal.SIGINT)}
        summary.update(interrupted=first["signal_name"], signal=first["signal"])
        return summary
    log(f"jaxmec sweep: wrote {csv_path} and {md_path}")
    return summary
