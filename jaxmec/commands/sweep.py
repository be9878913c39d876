"""``jaxmec sweep CONFIG --out DIR`` (:mod:`jaxmec.experiment.sweep`; the file format is documented there)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from jaxmec.commands import HelpFormatter, add_backend_flags
from jaxmec.commands.train import add_logger_flag


def _cmd(args: argparse.Namespace) -> int:
    from jaxmec.experiment.sweep.run import run_sweep

    summary = run_sweep(
        args.config,
        args.out,
        overwrite=args.overwrite,
        resume=args.resume,
        dry_run=args.dry_run,
        evaluate=not args.no_eval,
        progress=not args.no_progress,
        memory_limit=args.memory_limit,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
        logger=args.logger,
    )
    if summary.get("dry_run"):
        return 0
    if summary.get("interrupted"):
        print(
            f"jaxmec: sweep interrupted by {summary['interrupted']}; checkpoints written; continue with: "
            f"jaxmec sweep {args.config} --out {args.out} --resume"
            + (f" --workers {args.workers}" if args.workers != 1 else "")
            + (f" --backend {args.backend}" if args.backend != "local" else "")
            + (f" --logger {args.logger}" if args.logger != "none" else ""),
            file=sys.stderr,
        )
        return 128 + int(summary["signal"])
    if summary["failed"]:
        print(
            f"jaxmec: sweep finished with failed cell(s): {', '.join(summary['failed'])} (see their run.json)",
            file=sys.stderr,
        )
        return 1
    print((Path(args.out) / "results.md").read_text())
    return 0


def register(subparsers: Any) -> None:
    """Add ``sweep`` to the ``jaxmec`` CLI."""
    p = subparsers.add_parser(
        "sweep",
        help="a grid of training runs (algorithms x N x maps x physical parameters), results table",
        description=(
            "Train every cell of a grid (TOML: [base] TrainConfig keys, [grid] dotted key = [values]); "
            "cells that differ only in env_params / seed share one compiled, vmapped program. "
            "Evaluates every cell and writes OUT/results.csv and OUT/results.md. See docs/sweep.md."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("config", help="sweep TOML file ([base], [grid], optional [sweep])")
    p.add_argument("--out", required=True, help="sweep folder")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument("--resume", action="store_true", help="continue the sweep in --out (skips finished cells)")
    p.add_argument("--dry-run", action="store_true", help="validate, print the cells and groups, write nothing")
    p.add_argument("--no-eval", action="store_true", help="train only (a later --resume evaluates)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument(
        "--memory-limit",
        default=None,
        metavar="BYTES",
        help="refuse groups whose estimated memory exceeds this (e.g. 8G, none); default as jaxmec train",
    )
    add_logger_flag(p, "every cell (in its run folder)")
    add_backend_flags(p, "compiled group (training, then its evaluation)")
    p.set_defaults(func=_cmd)
