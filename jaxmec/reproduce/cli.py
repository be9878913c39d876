"""``jaxmec reproduce --profile {quick,paper} --out DIR``."""

from __future__ import annotations

import argparse
import json
import shlex
import sys
import time
from pathlib import Path


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``reproduce`` subcommand."""
    p = sub.add_parser(
        "reproduce",
        help="run the paper's experiments (Fig. 6-10) on both maps and write CSV, figures and a report",
        description=(
            "Train and evaluate every method of the paper's Fig. 6-10 on both shipped maps (a resumable job "
            "list; seeds vmapped in each job), then write OUT/curves.csv, OUT/eval.csv, OUT/claims.csv, "
            "OUT/figures/*.png and OUT/report.md. Rerunning with the same --out resumes: finished jobs are not "
            "recomputed. Profiles: quick (a few minutes; checks the pipeline, not the claims) and paper "
            "(the paper's 5000 episodes per seed, 5 seeds, both maps; about 50 min on 2 cores with --workers 2)."
        ),
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("--profile", choices=("quick", "paper"), default="quick")
    p.add_argument("--out", required=True, help="output folder (resumed if it holds the same profile)")
    p.add_argument("--overwrite", action="store_true", help="delete an existing --out first")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    p.add_argument("--report-only", action="store_true",
                   help="rebuild the CSVs, figures and report from the finished jobs, train nothing")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--workers", type=int, default=1,
                   help="jobs run at once in worker processes, each on one CPU device, longest first "
                        "(one per core: 2 on a 2-core machine)")
    p.set_defaults(func=_cmd_reproduce)


def _fmt_s(s: float) -> str:
    return f"{s / 60:.1f} min ({s:.0f} s)"


#: ``OUT/calls.json``: one entry per ``jaxmec reproduce`` call that ran jobs (command, start, wall time, load),
#: so that the report states the whole wall time of a reproduction that was interrupted and resumed.
CALLS_FILE = "calls.json"


def _read_calls(out: Path) -> list[dict]:
    path = out / CALLS_FILE
    if not path.exists():
        return []
    try:
        calls = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        from jaxmec.errors import ConfigError

        raise ConfigError(f"{path}: unreadable ({exc}); delete it (the report then omits earlier calls)") from exc
    return calls if isinstance(calls, list) else []


def _record_call(out: Path, entry: dict) -> list[dict]:
    from jaxmec.runner import atomic_write_text

    calls = [*_read_calls(out), entry]
    atomic_write_text(out / CALLS_FILE, json.dumps(calls, indent=2) + "\n")
    return calls


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from jaxmec.reproduce import jobs as jl
    from jaxmec.reproduce.collect import collect
    from jaxmec.reproduce.profiles import PROFILES, make_jobs
    from jaxmec.reproduce.report import load_average, write_outputs

    profile = PROFILES[args.profile]
    job_list = make_jobs(profile)
    if args.dry_run:
        for j in job_list:
            print(f"{j.name:<32} {j.kind:<7} seeds={profile.num_seeds} total_steps={j.config['total_steps']}"
                  f"{'  +references' if j.references else ''}")
        print(f"{len(job_list)} jobs")
        return 0
    out = Path(args.out)
    load_start = load_average()
    started = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    t0 = time.perf_counter()
    if args.report_only:
        if not (out / "jobs.json").exists():
            from jaxmec.errors import ConfigError

            raise ConfigError(f"--report-only: {out} holds no reproduction (no jobs.json)")
        status = {"interrupted": False}
    else:
        status = jl.run_all(profile, out, overwrite=args.overwrite, progress=not args.no_progress,
                            workers=args.workers)
    table = json.loads((out / "jobs.json").read_text())["jobs"]
    train_s = sum(e.get("train_s") or 0.0 for e in table.values())
    eval_s = sum(e.get("eval_s") or 0.0 for e in table.values())
    done = sum(1 for e in table.values() if e.get("status") == "done")
    command = f"jaxmec reproduce --profile {profile.name} --out {shlex.quote(str(out))}"
    if args.workers > 1:
        command += f" --workers {args.workers}"
    if not args.report_only:
        calls = _record_call(out, {"command": command, "started_utc": started, "wall_s": time.perf_counter() - t0,
                                   "load_start": load_start, "load_end": load_average(), "jobs_done": done})
    else:
        calls = _read_calls(out)
    wall = (f"{_fmt_s(train_s + eval_s)} of job time over {done} of {len(job_list)} jobs "
            f"(training {_fmt_s(train_s)}, evaluation {_fmt_s(eval_s)})")
    if calls:
        total = sum(c["wall_s"] for c in calls)
        wall += (f"; {len(calls)} call{'s' if len(calls) > 1 else ''} of `jaxmec reproduce` "
                 f"({', '.join(_fmt_s(c['wall_s']) for c in calls)}): **{_fmt_s(total)}** wall clock in all")
    else:
        wall += f"; this call {_fmt_s(time.perf_counter() - t0)}"
    curves, evals = collect(out, profile, job_list)
    meta = {
        "command": calls[0]["command"] if calls else command,
        "load_start": calls[0]["load_start"] if calls else load_start,
        "load_end": calls[-1]["load_end"] if calls else load_average(),
        "wall": wall,
    }
    report = write_outputs(out, profile, curves, evals, meta)
    print(f"jaxmec reproduce: {done}/{len(job_list)} jobs done; wrote {report}", file=sys.stderr)
    if status.get("interrupted"):
        print("jaxmec reproduce: interrupted; rerun the same command to continue (finished jobs are kept)",
              file=sys.stderr)
        return 130
    return 0
