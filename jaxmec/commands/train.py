"""``jaxmec train``, ``jaxmec eval`` and ``jaxmec render``.

The training options without a default here (``--algo``, ``--uavs``, ...) fall back to the
``--config`` file and then to :class:`jaxmec.experiment.config.TrainConfig`'s defaults, which
their help texts quote (``tests/test_commands.py`` checks that the quotes are current).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from jaxmec.commands import HelpFormatter

#: ``--flag`` -> the dotted TrainConfig key it sets (the help texts quote these keys' defaults).
TRAIN_FLAGS: dict[str, str] = {
    "algo": "algo",
    "scenario": "scenario",
    "uavs": "env.num_uavs",
    "envs": "ppo.num_envs",
    "seeds": "num_seeds",
    "total_steps": "total_steps",
    "seed": "seed",
}
#: The choices of ``--logger`` (:data:`jaxmec.experiment.trackers.LOGGERS`; not imported here, so that
#: ``jaxmec --help`` starts without JAX; tests/test_trackers.py checks that they agree).
LOGGERS: tuple[str, ...] = ("none", "tensorboard", "wandb")


def add_logger_flag(p: argparse.ArgumentParser, what: str = "the training", default: str | None = "none") -> None:
    """Add ``--logger`` (the experiment tracker, docs/training.md "Experiment trackers") to ``p``."""
    p.add_argument(
        "--logger",
        default=default,
        choices=LOGGERS,
        help=f"experiment tracker of {what}: tensorboard = event files in RUN/logs/tensorboard/seed_<s>/ "
        "(pip install 'jaxmec[tensorboard]'), wandb = Weights & Biases offline runs in RUN/logs/wandb/ "
        "(pip install 'jaxmec[wandb]'; $WANDB_MODE overrides offline); one curve per training seed",
    )


def train_overrides(args: argparse.Namespace) -> dict[str, Any]:
    """The nested config overrides of ``jaxmec train``'s flags (``--set`` last, so it wins)."""
    from jaxmec.validation import merge, nest_dotted, parse_set

    over: dict[str, Any] = {}
    for flag, key in TRAIN_FLAGS.items():
        value = getattr(args, flag)
        if value is not None and flag == "uavs":
            sizes = parse_uavs(value)
            nest_dotted(key, max(sizes), over)
            if len(sizes) > 1:  # one policy across fleet sizes: each episode draws N, padded to the largest
                nest_dotted("env.fleet_sizes", sizes, over)
        elif value is not None:
            nest_dotted(key, value, over)
    return merge(over, parse_set(args.set or []))


def parse_uavs(text: str, several: bool = True) -> list[int]:
    """The fleet sizes of ``--uavs`` (``"5"`` or ``"3,5,8"``), sorted; ConfigError naming the flag otherwise."""
    from jaxmec.errors import ConfigError

    parts = [p.strip() for p in str(text).split(",")]
    if not all(p.isdigit() for p in parts):
        lists = " or a list such as 3,5,8" if several else ""
        raise ConfigError(f"--uavs: expected a positive integer{lists}, got {text!r}")
    sizes = [int(p) for p in parts]
    if len(sizes) > 1 and not several:
        raise ConfigError(f"--uavs: expected one fleet size, got {text!r}")
    if min(sizes) < 1:
        raise ConfigError(f"--uavs: a fleet needs at least one UAV, got {text!r}")
    if len(set(sizes)) != len(sizes):
        raise ConfigError(f"--uavs: {text!r} lists a fleet size twice")
    return sorted(sizes)


def _cmd_train(args: argparse.Namespace) -> int:
    from jaxmec.experiment import devices

    # Before any JAX computation: join a multi-host run if one is configured (flags or $JAXMEC_*).
    devices.initialize(args.coordinator, args.num_processes, args.process_id)
    from jaxmec.experiment.config import config_dict, load_json, train_config
    from jaxmec.experiment.train import train
    from jaxmec.validation import load_toml, merge

    base = config_dict(load_json(Path(args.out) / "config.json")) if args.resume else {}
    if args.config:
        base = merge(base, load_toml(args.config))
    cfg = train_config(merge(base, train_overrides(args)))
    summary = train(
        cfg,
        args.out,
        resume=args.resume,
        overwrite=args.overwrite,
        progress=not args.no_progress,
        stop_after=args.stop_after_updates,
        memory_limit=args.memory_limit,
        num_devices=args.devices,
        shard=args.shard,
        logger=args.logger,
        command=getattr(args, "command_line", None),
    )
    if devices.is_primary():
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


def eval_output(args: argparse.Namespace) -> Path:
    """``jaxmec eval``'s JSON path: ``-o``, else RUN/eval.json, RUN/eval_<MAP>.json with ``--scenario``, or
    <POLICY>_eval_<MAP>.json beside an exported ``--policy`` (in the working folder for a shipped policy's name;
    MAP: the map's name, or its file's stem)."""
    if args.output:
        return Path(args.output)
    tail = ""
    if getattr(args, "uavs", None) is not None:
        tail += f"_n{args.uavs}"
    if getattr(args, "failures", None) is not None:
        tail += "_" + _slug(f"fail-{args.failures}")
    if args.scenario is None:
        return Path(args.run) / f"eval{tail}.json"
    slug = _slug(Path(args.scenario).name.removesuffix(".npz")) or "map"
    if args.policy is None:
        return Path(args.run) / f"eval_{slug}{tail}.json"
    return Path(args.policy).with_name(f"{Path(args.policy).stem}_eval_{slug}{tail}.json")


def _slug(name: str) -> str:
    """``name`` as a file-name part: letters, digits and ``_.-``, anything else ``-``."""
    return "".join(c if c.isalnum() or c in "_.-" else "-" for c in name).strip("-")


def check_eval_flags(args: argparse.Namespace) -> None:
    """ConfigError for a bad combination of ``jaxmec eval``'s ``--run`` / ``--policy`` / ``--scenario`` / ``--step``."""
    from jaxmec.errors import ConfigError

    if args.run is not None and args.policy is not None:
        raise ConfigError(
            "--run / --policy: give one of them, not both (--run RUN evaluates a run folder, "
            "--policy FILE a policy written by jaxmec export)"
        )
    if args.run is None and args.policy is None:
        raise ConfigError(
            "--run / --policy: expected one of them (--run RUN: a run folder; --policy FILE: a "
            "policy written by jaxmec export)"
        )
    if args.scenario is not None and not args.scenario.strip():
        raise ConfigError("--scenario: expected a map (grid10, berlin, a trace .npz path or synthetic), got ''")
    if args.policy is not None and args.scenario is None:
        raise ConfigError(
            "--policy: needs --scenario MAP (an exported policy carries no traces; e.g. --scenario "
            "grid10, or the manifest's training.scenario)"
        )
    if args.policy is not None and args.step is not None:
        raise ConfigError(
            "--step: only with --run (an exported policy holds one checkpoint; choose it with jaxmec export --step)"
        )
    if args.uavs is not None:
        args.uavs = parse_uavs(args.uavs, several=False)[0]
    if args.failures is not None:
        from jaxmec.sim.config import failure_spec

        try:
            failure_spec(args.failures, 10**9)
        except ConfigError as exc:
            raise ConfigError(f"--failures: {exc}") from None
    out = eval_output(args)
    if out.is_dir():
        raise ConfigError(f"-o/--output: {out} is a directory; expected a JSON file path")


def _cmd_eval(args: argparse.Namespace) -> int:
    from jaxmec.errors import ConfigError
    from jaxmec.experiment import trackers
    from jaxmec.experiment.evaluate import evaluate_policy_file, evaluate_run, format_table
    from jaxmec.experiment.files import atomic_write_text

    check_eval_flags(args)
    # An evaluation on another map (--scenario) or of an exported file is not the run's own: not logged.
    loggers = [] if (args.no_log or args.policy) else trackers.recorded_loggers(args.run)
    if loggers and args.scenario is not None:
        print(
            f"jaxmec: note: an evaluation on --scenario {args.scenario} is not logged to the run's trackers "
            f"({', '.join(loggers)})",
            file=sys.stderr,
        )
        loggers = []
    for logger in loggers:  # a missing package is reported before the evaluation runs
        try:
            trackers.check_logger(logger)
        except ConfigError as exc:
            raise ConfigError(
                f"{exc}; the run logged its training to {logger}: install it, or pass --no-log "
                "to evaluate without logging"
            ) from exc
    common = dict(
        episodes=args.episodes,
        replicates=args.replicates,
        seed=args.seed,
        references=not args.no_references,
        oracle_rows=not args.no_oracle,
        uavs=args.uavs,
        failures=args.failures,
    )
    if args.policy is not None:
        result = evaluate_policy_file(args.policy, args.scenario, **common)
    else:
        result = evaluate_run(args.run, step=args.step, scenario=args.scenario, **common)
    text = json.dumps(result, indent=2)
    out = eval_output(args)
    atomic_write_text(out, text + "\n")
    print(format_table(result))
    if args.json:
        print(text)
    print(f"wrote {out}", file=sys.stderr)
    if loggers:
        trackers.log_eval_to_run(args.run, result, loggers)
        print(f"logged the evaluation to {', '.join(loggers)} ({Path(args.run) / trackers.LOG_DIR})", file=sys.stderr)
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    from jaxmec.experiment.render import render_run

    path = render_run(
        args.run,
        args.output,
        seed_index=args.train_seed,
        episode_seed=args.seed,
        frames=args.frames,
        policy=args.policy,
    )
    print(f"wrote {path}")
    return 0


def register(subparsers: Any) -> None:
    """Add ``train``, ``eval`` and ``render`` to the ``jaxmec`` CLI."""
    _add_train(subparsers)
    _add_eval(subparsers)
    _add_render(subparsers)


def _add_train(subparsers: Any) -> None:
    """``jaxmec train``: what to train, its budget and its run folder; the device flags."""
    p = subparsers.add_parser(
        "train",
        help="train M-AGCDRL or a baseline (end-to-end jitted, seeds vmapped)",
        description=(
            "Train an algorithm on a scenario. Precedence: defaults < --config TOML < flags (--set last). "
            "Writes config.json, metrics.jsonl/.csv, run.json and orbax checkpoints to --out."
        ),
        formatter_class=HelpFormatter,
    )
    p.add_argument(
        "--algo", help="algorithm: magcdrl, ac, qlearning, om-qlearning, random, static, greedy (default magcdrl)"
    )
    p.add_argument(
        "--scenario",
        help="grid10, berlin, a trace .npz path, or synthetic[:SEED]; several, "
        "comma-separated (grid10,berlin), train one policy across those maps (default grid10)",
    )
    p.add_argument(
        "--uavs",
        help="N, number of UAVs (env.num_uavs; default 5); a list such as 3,5,8 trains one policy across those fleet "
        "sizes (env.fleet_sizes: each episode draws one; env.num_uavs is their maximum)",
    )
    p.add_argument("--envs", type=int, help="parallel envs per seed (ppo.num_envs; default 64)")
    p.add_argument("--seeds", type=int, help="independent training seeds, trained in parallel (default 4)")
    p.add_argument(
        "--total-steps",
        type=int,
        help="training budget in env slots per seed (default 800000); "
        "with --resume, a larger value extends the run, finished or not (docs/training.md)",
    )
    p.add_argument("--seed", type=int, help="master PRNG seed (default 0)")
    _add_run_folder_flags(p)
    _add_device_flags(p)
    p.set_defaults(func=_cmd_train)


def _add_run_folder_flags(p: Any) -> None:
    """``train``'s run folder, config sources, resume and limits."""
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--config", help="a TOML file of TrainConfig keys (see jaxmec.experiment.config)")
    p.add_argument(
        "--set",
        action="append",
        metavar="KEY=VALUE",
        help="override any field, dotted, value as TOML (e.g. ppo.lr=1e-3, env.reward='mos'); repeatable",
    )
    p.add_argument("--resume", action="store_true", help="continue the run in --out")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out")
    p.add_argument(
        "--stop-after-updates",
        type=int,
        default=None,
        metavar="K",
        help="stop (with a checkpoint) after K updates in this call; continue with --resume",
    )
    p.add_argument(
        "--memory-limit",
        default=None,
        metavar="BYTES",
        help="refuse runs whose estimated memory exceeds this (e.g. 8G, 512M, none); default "
        "$JAXMEC_MEMORY_LIMIT, else the accelerator's free memory or MemAvailable",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    add_logger_flag(
        p,
        "this run (not part of the config; --resume keeps the run's last logger unless given; default none)",
        default=None,
    )


def _add_device_flags(p: Any) -> None:
    """``train``'s devices and hosts."""
    g = p.add_argument_group("devices and hosts (docs/scaling.md)")
    g.add_argument(
        "--devices",
        type=int,
        default=None,
        metavar="N",
        help="use the first N of the devices JAX sees (default: all; 1 = no sharding)",
    )
    g.add_argument(
        "--shard",
        default="auto",
        choices=("auto", "env", "seed", "none"),
        help="what to split over the devices: auto = seeds as far as num_seeds divides, the rest envs "
        "(falls back to fewer devices with a note if ppo.num_envs does not divide); env/seed = all "
        "devices on that axis (error if it does not divide); none = one device",
    )
    g.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="multi-host: address of process 0 (default $JAXMEC_COORDINATOR)",
    )
    g.add_argument(
        "--num-processes",
        type=int,
        default=None,
        metavar="P",
        help="multi-host: number of processes (default $JAXMEC_NUM_PROCESSES)",
    )
    g.add_argument(
        "--process-id",
        type=int,
        default=None,
        metavar="I",
        help="multi-host: this process's index, 0..P-1 (default $JAXMEC_PROCESS_ID)",
    )


def _add_eval(subparsers: Any) -> None:
    """``jaxmec eval``: what to evaluate, on which episodes, and where the table goes."""
    e = subparsers.add_parser(
        "eval",
        help="evaluate a run (or an exported policy) against the reference policies and the oracle (95%% CIs)",
        description=(
            "Evaluation on held-out trace seeds / start frames, the same episodes for every row: the trained "
            "policy (deterministic and sampled), the random / static / greedy references and the oracle, "
            "lookahead-planner and BS-only rows; one replicate per training seed; prints mean MOS, "
            "offloading rate, UAVs offloading and the share of the oracle's gain with 95% CIs across "
            "replicates, and writes JSON. --scenario MAP evaluates on another map's held-out trace seeds "
            "(under the run's own split), --policy FILE a policy written by jaxmec export "
            '(docs/training.md, "Export").'
        ),
        formatter_class=HelpFormatter,
    )
    e.add_argument("--run", help="run directory (or --policy)")
    e.add_argument(
        "--policy",
        metavar="FILE|NAME",
        help="evaluate a policy file written by jaxmec export, or a policy shipped with jaxmec by name "
        "(general: one policy for any map and fleet size), instead of a run (needs --scenario; its "
        "replicates all play the exported training seed)",
    )
    e.add_argument(
        "--scenario",
        metavar="MAP",
        help="evaluate on this map's held-out trace seeds: grid10, berlin, a trace .npz path or "
        "synthetic[:SEED] (default: the run's own map); the table names both maps; not logged to "
        "the run's trackers",
    )
    _add_episode_flags(e)
    _add_eval_output_flags(e)
    e.set_defaults(func=_cmd_eval)


def _add_episode_flags(e: Any) -> None:
    """``eval``'s episodes, replicates, checkpoint, fleet and failures."""
    e.add_argument("--episodes", type=int, default=32, help="episodes per replicate")
    e.add_argument(
        "--replicates",
        type=int,
        default=None,
        help="replicates of the reference policies (default: the run's seeds, at least 3; "
        "with --policy 3, also of the trained rows)",
    )
    e.add_argument("--seed", type=int, default=12345, help="PRNG seed of the episode draws")
    e.add_argument(
        "--step",
        type=int,
        default=None,
        metavar="UPDATE",
        help="evaluate the checkpoint of this update (default: the newest that restores)",
    )
    e.add_argument(
        "--uavs",
        metavar="N",
        help="evaluate with N UAVs (default: the run's env.num_uavs); the network's weights do not depend on N",
    )
    e.add_argument(
        "--failures",
        metavar="SPEC",
        help="evaluate with UAV failures (env.failures: slot:K or rate:P; default: the run's, none); with slot:K "
        "every row also reports the MOS of the slots after the failure and its share of the oracle gain there",
    )


def _add_eval_output_flags(e: Any) -> None:
    """``eval``'s rows and outputs."""
    e.add_argument("--no-references", action="store_true", help="skip the random/static/greedy references")
    e.add_argument(
        "--no-oracle",
        action="store_true",
        help="skip the oracle, lookahead and BS-only rows (and the share of oracle gain)",
    )
    e.add_argument(
        "-o",
        "--output",
        help="JSON output (default RUN/eval.json; with --scenario "
        "RUN/eval_MAP.json; with --policy FILE_eval_MAP.json beside the file)",
    )
    e.add_argument("--json", action="store_true", help="also print the JSON")
    e.add_argument(
        "--no-log",
        action="store_true",
        help="do not log the evaluation to the run's experiment trackers (run.json's loggers)",
    )


def _add_render(subparsers: Any) -> None:
    """``jaxmec render``: one episode of a run as a GIF or PNG."""
    r = subparsers.add_parser(
        "render", help="draw one episode of a run (GIF animation or PNG summary)", formatter_class=HelpFormatter
    )
    r.add_argument("--run", required=True, help="run directory")
    r.add_argument("-o", "--output", required=True, help="episode.gif or episode.png")
    r.add_argument("--train-seed", type=int, default=0, help="which training seed's policy")
    r.add_argument("--seed", type=int, default=0, help="PRNG seed of the episode")
    r.add_argument("--frames", type=int, default=None, help="slots to draw (default: the whole episode)")
    r.add_argument(
        "--policy",
        default="trained",
        choices=("trained", "sampled", "random", "static", "greedy"),
        help="policy to draw: the trained one (deterministic or sampled) or a reference",
    )
    r.set_defaults(func=_cmd_render)
