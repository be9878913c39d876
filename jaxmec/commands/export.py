"""``jaxmec export``: write one training seed's policy of a run as a self-contained file.

The work is :func:`jaxmec.experiment.export.export_run`; ``jaxmec.load_policy(FILE)`` reads the file back
and ``jaxmec eval --policy FILE --scenario MAP`` evaluates it (docs/training.md).
"""

from __future__ import annotations

import argparse
import sys
from typing import Any

from jaxmec.commands import HelpFormatter


def _cmd_export(args: argparse.Namespace) -> int:
    from jaxmec.experiment.export import export_run

    m = export_run(args.run, args.output, train_seed=args.train_seed, step=args.step, overwrite=args.overwrite)
    t = m["training"]
    print(
        f"wrote {args.output}: {m['algo']} policy of {args.run} (training seed {t['train_seed']}, update "
        f"{t['checkpoint_update']}, N={m['num_agents']}, {m['num_actions']} actions, "
        f"{m['parameters']['count']} parameters)",
        file=sys.stderr,
    )
    return 0


def register(subparsers: Any) -> None:
    """Add ``export`` to the ``jaxmec`` CLI."""
    p = subparsers.add_parser(
        "export",
        help="write a trained policy as a self-contained file (jaxmec.load_policy, jaxmec eval --policy)",
        description=(
            "Write one training seed's policy of a run (magcdrl or ac: the policies that read nothing but "
            "the observation) to a zip of manifest.json (network config, observation spec, action set, "
            "algorithm, jaxmec and format versions, env config) and params.npz (the parameters; no optimizer "
            "state, no traces, no pickle), atomically. Read it with jaxmec.load_policy(FILE)."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument("--run", required=True, help="run directory")
    p.add_argument("-o", "--output", required=True, metavar="FILE", help="the policy file to write, e.g. policy.zip")
    p.add_argument("--train-seed", type=int, default=0, help="which training seed's policy (0..num_seeds-1)")
    p.add_argument(
        "--step",
        type=int,
        default=None,
        metavar="UPDATE",
        help="export the checkpoint of this update (default: the newest that restores)",
    )
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file")
    p.set_defaults(func=_cmd_export)
