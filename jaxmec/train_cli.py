"""``jaxmec train``, ``jaxmec eval`` and ``jaxmec render`` subcommands.

Heavy imports (jax, orbax, matplotlib) happen inside the callables so that
``jaxmec --help`` stays fast.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any


def _train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    from jaxmec.train_config import parse_set

    over: dict[str, Any] = {}
    simple = {
        "algo": args.algo,
        "scenario": args.scenario,
        "num_uavs": args.uavs,
        "num_seeds": args.seeds,
        "total_steps": args.total_steps,
        "seed": args.seed,
    }
    over.update({k: v for k, v in simple.items() if v is not None})
    if args.envs is not None:
        over["ppo"] = {"num_envs": args.envs}
    from jaxmec.train_config import merge

    return merge(over, parse_set(args.set or []))


def _cmd_train(args: argparse.Namespace) -> int:
    from jaxmec import distributed, runner

    # Before any JAX computation: join a multi-host run if one is configured (flags or $JAXMEC_*).
    distributed.initialize(args.coordinator, args.num_processes, args.process_id)
    from jaxmec.train_config import from_dict, load_json, load_toml, merge, to_dict

    over = _train_overrides(args)
    if args.resume:
        base = to_dict(load_json(f"{args.out}/config.json"))
        if args.config:
            base = merge(base, load_toml(args.config))
        cfg = from_dict(merge(base, over))
    else:
        base = load_toml(args.config) if args.config else {}
        cfg = from_dict(merge(base, over))
    summary = runner.run(
        cfg,
        args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        stop_after=args.stop_after_updates,
        memory_limit=args.memory_limit,
        devices=args.devices,
        shard=args.shard,
    )
    if distributed.is_primary():
        print(json.dumps(summary))
    if summary.get("interrupted"):
        print(
            f"jaxmec: interrupted by {summary['interrupted']} at update {summary['updates']} of "
            f"{summary['num_updates']}; checkpoint written; continue with: jaxmec train --out "
            f"{args.out} --resume",
            file=sys.stderr,
        )
        return 128 + int(summary["signal"])
    return 0


def _cmd_eval(args: argparse.Namespace) -> int:
    from jaxmec import evaluate

    result = evaluate.evaluate_run(
        args.run,
        episodes=args.episodes,
        replicates=args.replicates,
        seed=args.seed,
        references=not args.no_references,
        oracle=not args.no_oracle,
    )
    text = json.dumps(result, indent=2)
    out = args.output or f"{args.run}/eval.json"
    from pathlib import Path

    from jaxmec.runner import atomic_write_text

    atomic_write_text(Path(out), text + "\n")
    print(evaluate.format_table(result))
    if args.json:
        print(text)
    print(f"wrote {out}", file=sys.stderr)
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from jaxmec import render

    path = render.render_run(
        args.run, args.output, seed_index=args.train_seed, episode_seed=args.seed,
        frames=args.frames, policy=args.policy,
    )
    print(f"wrote {path}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``train``, ``eval`` and ``render`` to the ``jaxmec`` CLI."""
    fmt = argparse.ArgumentDefaultsHelpFormatter
    p = subparsers.add_parser(
        "train",
        help="train M-AGCDRL or a baseline (end-to-end jitted, seeds vmapped)",
        description=(
            "Train an algorithm on a scenario. Precedence: defaults < --config TOML < flags. "
            "Writes config.json, metrics.jsonl/.csv, run.json and orbax checkpoints to --out."
        ),
        formatter_class=fmt,
    )
    p.add_argument("--algo", help="algorithm (magcdrl, ac, ...; default magcdrl)")
    p.add_argument(
        "--scenario", help="grid10, berlin, a trace .npz path, or synthetic (default grid10)"
    )
    p.add_argument("--uavs", type=int, help="N, number of UAVs (default 5)")
    p.add_argument("--envs", type=int, help="parallel envs per seed (ppo.num_envs)")
    p.add_argument("--seeds", type=int, help="independent training seeds (default 3)")
    p.add_argument("--total-steps", type=int, help="env slots per seed")
    p.add_argument("--seed", type=int, help="master PRNG seed (default 0)")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--config", help="TOML file (see jaxmec.train_config)")
    p.add_argument(
        "--set", action="append", metavar="KEY=VALUE",
        help="override any field, dotted, value as TOML (e.g. ppo.lr=1e-3, env.reward='mos')",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument(
        "--stop-after-updates", type=int, default=None,
        help="stop (with a checkpoint) after this many updates; continue with --resume",
    )
    p.add_argument(
        "--memory-limit", default=None, metavar="BYTES",
        help="refuse runs whose estimated memory exceeds this (e.g. 8G, 512M, none); default "
        "$JAXMEC_MEMORY_LIMIT, else the accelerator's free memory or MemAvailable",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("devices and hosts (docs/scaling.md)")
    g.add_argument(
        "--devices", type=int, default=None, metavar="N",
        help="use the first N of the devices JAX sees (default: all; 1 = no sharding)",
    )
    g.add_argument(
        "--shard", default="auto", choices=("auto", "env", "seed", "none"),
        help="what to split over the devices: auto = seeds as far as num_seeds divides, the rest "
        "envs (falls back to fewer devices with a note if ppo.num_envs does not divide); env/seed "
        "= all devices on that axis (error if it does not divide); none = one device",
    )
    g.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="multi-host: address of process 0 (default $JAXMEC_COORDINATOR)")
    g.add_argument("--num-processes", type=int, default=None, metavar="P",
                   help="multi-host: number of processes (default $JAXMEC_NUM_PROCESSES)")
    g.add_argument("--process-id", type=int, default=None, metavar="I",
                   help="multi-host: this process's index, 0..P-1 (default $JAXMEC_PROCESS_ID)")
    p.set_defaults(func=_cmd_train)

    e = subparsers.add_parser(
        "eval",
        help="greedy evaluation of a run vs random and static policies (95%% CIs)",
        description=(
            "Deterministic greedy evaluation on held-out trace seeds / start frames; one "
            "replicate per training seed; prints mean MOS, offloading rate and UAVs "
            "offloading with 95% CIs across replicates, and writes JSON."
        ),
        formatter_class=fmt,
    )
    e.add_argument("--run", required=True, help="run directory")
    e.add_argument("--episodes", type=int, default=32, help="episodes per replicate")
    e.add_argument(
        "--replicates", type=int, default=None,
        help="replicates for the reference policies (default: the run's seeds, at least 3)",
    )
    e.add_argument("--seed", type=int, default=12345, help="PRNG seed of the episode draws")
    e.add_argument("--no-references", action="store_true", help="skip the random/static/greedy references")
    e.add_argument("--no-oracle", action="store_true",
                   help="skip the oracle and BS-only rows (and the share of oracle gain)")
    e.add_argument("-o", "--output", help="JSON output (default RUN/eval.json)")
    e.add_argument("--json", action="store_true", help="also print the JSON")
    e.set_defaults(func=_cmd_eval)

    r = subparsers.add_parser(
        "render",
        help="draw one episode of a run (GIF animation or PNG summary)",
        formatter_class=fmt,
    )
    r.add_argument("--run", required=True, help="run directory")
    r.add_argument("-o", "--output", required=True, help="episode.gif or episode.png")
    r.add_argument("--train-seed", type=int, default=0, help="which training seed's policy")
    r.add_argument("--seed", type=int, default=0, help="PRNG seed of the episode")
    r.add_argument("--frames", type=int, default=None, help="slots to draw (default: episode)")
    r.add_argument(
        "--policy", default="trained", choices=("trained", "random", "static"),
        help="policy to render",
    )
    r.set_defaults(func=_cmd_render)
