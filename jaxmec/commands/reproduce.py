"""``jaxmec reproduce --profile {quick,paper} --out DIR`` (:mod:`jaxmec.experiment.reproduce`)."""

from __future__ import annotations

import argparse
import sys

from jaxmec.commands import HelpFormatter, add_backend_flags
from jaxmec.commands.train import add_logger_flag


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
            "(the paper's 5000 episodes per seed, 5 seeds, both maps, both information cases; about 2 h on 2 cores "
            "with --workers 2)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--profile",
        choices=("quick", "paper"),
        default="quick",
        help="quick = the pipeline in minutes; paper = the paper's budgets (docs/reproduce.md)",
    )
    p.add_argument(
        "--information",
        default=None,
        metavar="CASES",
        help="information cases, comma-separated (default: global,local): global = each agent sees the whole "
        "environment, the other UAVs included; local = itself and what lies within env_params.sensing_range_m, "
        "the others only through the GAT (docs/reproduce.md)",
    )
    p.add_argument("--out", required=True, help="output folder (resumed if it holds the same profile)")
    p.add_argument("--overwrite", action="store_true", help="delete an existing --out first")
    p.add_argument("--dry-run", action="store_true", help="list the jobs and exit")
    p.add_argument(
        "--report-only",
        action="store_true",
        help="rebuild the CSVs, figures and report from the finished jobs, train nothing",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_logger_flag(p, "every job's training and evaluation (in OUT/runs/<job>/)")
    add_backend_flags(p, "job")
    p.set_defaults(func=_cmd_reproduce)


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from jaxmec.experiment.reproduce.profiles import parse_information
    from jaxmec.experiment.reproduce.run import plan, reproduce

    information = parse_information(args.information)
    if args.dry_run:
        print(plan(args.profile, information))
        return 0
    status = reproduce(
        args.profile,
        args.out,
        information=information,
        overwrite=args.overwrite,
        report_only=args.report_only,
        progress=not args.no_progress,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
        logger=args.logger,
    )
    if status["interrupted"]:
        print(
            "jaxmec reproduce: interrupted; rerun the same command to continue (finished jobs are kept)",
            file=sys.stderr,
        )
        return 130
    return 0
