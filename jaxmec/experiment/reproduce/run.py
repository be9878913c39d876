"""``jaxmec reproduce``'s driver: run the job list, record the call, collect, write figures and the report."""

from __future__ import annotations

import dataclasses
import json
import shlex
import sys
import time
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError
from jaxmec.experiment.files import atomic_write_text, read_json
from jaxmec.experiment.reproduce.collect import collect
from jaxmec.experiment.reproduce.jobs import TABLE_FILE, read_table, run_all
from jaxmec.experiment.reproduce.profiles import PROFILES, Profile, make_jobs
from jaxmec.experiment.reproduce.report import load_average, write_outputs

#: ``OUT/calls.json``: one entry per ``jaxmec reproduce`` call that ran jobs (command, start, wall time, load),
#: so that the report states the whole wall time of a reproduction that was interrupted and resumed.
CALLS_FILE = "calls.json"


def _fmt_s(s: float) -> str:
    return f"{s / 60:.1f} min ({s:.0f} s)"


def read_calls(out: Path) -> list[dict[str, Any]]:
    """The recorded calls of a reproduction folder ([] if none)."""
    path = Path(out) / CALLS_FILE
    if not path.exists():
        return []
    calls = read_json(path, "reproduction folder", fix="delete it (the report then omits earlier calls)")
    return calls if isinstance(calls, list) else []


def record_call(out: Path, entry: dict[str, Any]) -> list[dict[str, Any]]:
    """Append ``entry`` to ``OUT/calls.json``; returns every call."""
    calls = [*read_calls(out), entry]
    atomic_write_text(Path(out) / CALLS_FILE, json.dumps(calls, indent=2) + "\n")
    return calls


def select_profile(profile_name: str, information: tuple[str, ...] | None = None) -> Profile:
    """The named profile, restricted to the ``information`` cases (``--information``; None: the profile's)."""
    profile = PROFILES[profile_name]
    return profile if information is None else dataclasses.replace(profile, information=tuple(information))


def plan(profile_name: str, information: tuple[str, ...] | None = None) -> str:
    """The job list of a profile, one line per job (``--dry-run``)."""
    profile = select_profile(profile_name, information)
    lines = [
        f"{j.name:<36} {j.kind:<7} cases={','.join(j.cases):<13} seeds={profile.num_seeds} "
        f"total_steps={j.config['total_steps']}{'  +references' if j.references else ''}"
        for j in make_jobs(profile)
    ]
    return "\n".join([*lines, f"{len(lines)} jobs"])


def _command(
    profile: Profile, out: Path, named_cases: bool, workers: int, backend: str, ray_address: str | None
) -> str:
    """The ``jaxmec reproduce`` command line that runs this reproduction (for the report)."""
    command = f"jaxmec reproduce --profile {profile.name} --out {shlex.quote(str(out))}"
    if named_cases:
        command += f" --information {','.join(profile.information)}"
    if workers > 1:
        command += f" --workers {workers}"
    if backend != "local":
        command += f" --backend {backend}" + (f" --ray-address {shlex.quote(ray_address)}" if ray_address else "")
    return command


def _calls_line(calls: list[dict[str, Any]], this_call_s: float) -> str:
    """The report's wall clock: every recorded call of ``jaxmec reproduce`` and their sum (or this call's)."""
    if not calls:
        return f"this call {_fmt_s(this_call_s)}"
    total = sum(c["wall_s"] for c in calls)
    return (
        f"{len(calls)} call{'s' if len(calls) > 1 else ''} of `jaxmec reproduce` "
        f"({', '.join(_fmt_s(c['wall_s']) for c in calls)}): **{_fmt_s(total)}** wall clock in all"
    )


def _record_this_call(
    out: Path, command: str, started: str, t0: float, load_start: Any, done: int
) -> list[dict[str, Any]]:
    """Append this call (that ran jobs) to ``OUT/calls.json``; returns every call."""
    entry = {
        "command": command,
        "started_utc": started,
        "wall_s": time.perf_counter() - t0,
        "load_start": load_start,
        "load_end": load_average(),
        "jobs_done": done,
    }
    return record_call(out, entry)


def reproduce(
    profile_name: str,
    out: str | Path,
    overwrite: bool = False,
    report_only: bool = False,
    progress: bool = True,
    workers: int = 1,
    backend: str = "local",
    ray_address: str | None = None,
    logger: str = "none",
    information: tuple[str, ...] | None = None,
) -> dict[str, Any]:
    """Run (or continue) a reproduction and rebuild its outputs.

    ``backend``/``ray_address``: where the jobs run (:func:`jaxmec.experiment.reproduce.jobs.run_all`).
    ``logger``: each job's experiment tracker (:mod:`jaxmec.experiment.trackers`).
    ``information``: the information cases to run (``--information``; None: the profile's, both).
    Returns ``{"report", "done", "total", "interrupted"}``.
    """
    profile = select_profile(profile_name, information)
    job_list = make_jobs(profile)
    out = Path(out)
    load_start = load_average()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    if report_only:
        if not (out / TABLE_FILE).exists():
            raise ConfigError(f"--report-only: {out} holds no reproduction (no {TABLE_FILE})")
        status: dict[str, Any] = {"interrupted": False}
    else:
        status = run_all(
            profile,
            out,
            overwrite=overwrite,
            progress=progress,
            workers=workers,
            backend=backend,
            ray_address=ray_address,
            logger=logger,
        )
    table = read_table(out)
    train_s = sum(e.get("train_s") or 0.0 for e in table.values())
    eval_s = sum(e.get("eval_s") or 0.0 for e in table.values())
    done = sum(1 for e in table.values() if e.get("status") == "done")
    command = _command(profile, out, information is not None, workers, backend, ray_address)
    calls = read_calls(out) if report_only else _record_this_call(out, command, started, t0, load_start, done)
    wall = (
        f"{_fmt_s(train_s + eval_s)} of job time over {done} of {len(job_list)} jobs "
        f"(training {_fmt_s(train_s)}, evaluation {_fmt_s(eval_s)}); {_calls_line(calls, time.perf_counter() - t0)}"
    )
    curves, evals = collect(out, profile, job_list)
    meta = {
        "command": calls[0]["command"] if calls else command,
        "load_start": calls[0]["load_start"] if calls else load_start,
        "load_end": calls[-1]["load_end"] if calls else load_average(),
        "wall": wall,
    }
    report = write_outputs(out, profile, curves, evals, meta)
    print(f"jaxmec reproduce: {done}/{len(job_list)} jobs done; wrote {report}", file=sys.stderr)
    return {"report": str(report), "done": done, "total": len(job_list), "interrupted": bool(status.get("interrupted"))}
