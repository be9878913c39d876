"""``jaxmec traces {build,generate,info,plot}``: build, inspect and draw SUMO trace banks (:mod:`jaxmec.traces`).

Module-level imports stay light (argparse only); SUMO, NumPy work and matplotlib are imported
inside the command functions (see :mod:`jaxmec.commands`).
"""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from jaxmec.commands import HelpFormatter

_FMT = HelpFormatter


def register(subparsers: Any) -> None:
    """Add the ``traces`` command with its ``build``, ``generate``, ``info`` and ``plot`` subcommands."""
    p = subparsers.add_parser(
        "traces",
        help="build, inspect and plot SUMO trace banks",
        description="SUMO traffic traces, simulated once with libsumo and stored as arrays.",
        formatter_class=_FMT,
    )
    sub = p.add_subparsers(dest="traces_command", required=True, metavar="SUBCOMMAND")
    _add_build(sub)
    _add_generate(sub)
    _add_info(sub)
    _add_plot(sub)


def _add_build(sub: Any) -> None:
    """``traces build``: the network source, the recording and the traffic."""
    b = sub.add_parser(
        "build",
        help="simulate a scenario with SUMO and write a trace bank (.npz)",
        description=(
            "Simulate one SUMO run per seed (1 s steps) and store frames every dt seconds "
            "after the warm-up. Give exactly one network source: --scenario, --net or --osm.\n\n"
            "--net/--osm builds calibrate the insertion period for --vehicles N (default: 70% of "
            "--max-slots) and switch on SUMO's gridlock measures (--anti-gridlock). At the end the "
            "build reports its health (vehicles in the area, overflow, stuck vehicles, short "
            "blocks) and warns on stderr when the bank looks gridlocked or overfull; --strict "
            "refuses such a bank instead (exit status 2, nothing written). See docs/traces.md."
        ),
        formatter_class=_FMT,
    )
    _add_source_flags(b)
    _add_recording_flags(b)
    _add_traffic_flags(b)
    b.add_argument(
        "--keep-work", default=None, metavar="DIR", help="keep intermediate files (network, weights, trips) in DIR"
    )
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_stuck_flags(b)
    b.set_defaults(func=cmd_build)


def _add_source_flags(b: argparse.ArgumentParser) -> None:
    """``traces build``'s network source (exactly one) and output."""
    src = b.add_argument_group("network source (exactly one)")
    src.add_argument(
        "--scenario",
        choices=["grid10", "berlin"],
        default=None,
        help="built-in scenario: grid10 = 10x10 junction grid, 100 m spacing, "
        "16.67 m/s (60 km/h); berlin = 1.5 km x 1.5 km crop of SUMO's Berlin OSM net",
    )
    src.add_argument(
        "--net", default=None, metavar="FILE.net.xml[.gz|.bz2]", help="a SUMO network file (plain, gzip or bzip2)"
    )
    src.add_argument(
        "--routes", default=None, metavar="FILE.rou.xml", help="routes/trips for --net (default: hotspot random trips)"
    )
    src.add_argument(
        "--osm",
        default=None,
        metavar="FILE.osm[.gz|.bz2]",
        help="an OpenStreetMap XML file (plain, gzip or bzip2), imported with "
        "netconvert (passenger roads, largest connected component)",
    )
    b.add_argument("-o", "--output", required=True, metavar="OUT.npz", help="trace bank to write")


def _add_recording_flags(b: argparse.ArgumentParser) -> None:
    """``traces build``'s seeds, time span, frame spacing and frame size."""
    b.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        default=None,
        metavar="SEED",
        help="SUMO/randomTrips seeds, one bank entry each (default: 0)",
    )
    b.add_argument("--num-seeds", type=int, default=None, metavar="S", help="shorthand for --seeds 0 1 ... S-1")
    b.add_argument(
        "--duration",
        type=float,
        default=3600.0,
        metavar="SECONDS",
        help="recorded time after the warm-up (s); a multiple of --dt",
    )
    b.add_argument("--dt", type=float, default=10.0, metavar="SECONDS", help="frame spacing (s); the env's slot length")
    b.add_argument(
        "--warmup",
        type=float,
        default=300.0,
        metavar="SECONDS",
        help="simulated but not recorded time before the first frame (s)",
    )
    b.add_argument(
        "--max-slots",
        type=int,
        default=128,
        metavar="M",
        help="vehicle slots per frame; vehicles beyond M are counted as overflow",
    )
    b.add_argument(
        "--margin", type=float, default=50.0, metavar="METRES", help="margin around the network's bounding box (m)"
    )


def _add_traffic_flags(b: argparse.ArgumentParser) -> None:
    """``traces build``'s demand, gridlock measures, health refusal and blocks."""
    b.add_argument(
        "--period",
        type=float,
        default=None,
        metavar="SECONDS",
        help="seconds between trip departures (randomTrips -p); default: the "
        "scenario's tuned value (grid10 0.95 s, berlin 2.0 s); for --net/--osm the "
        "period calibrated for --vehicles",
    )
    b.add_argument(
        "--vehicles",
        type=float,
        default=None,
        metavar="N",
        help="target mean number of vehicles in the area per frame (stored + "
        "overflow, at most --max-slots): the period is calibrated by pilot runs of the "
        "first seed until one lands within 5%% (at most 8; a given --period is the "
        "first guess); default: 70%% of --max-slots for --net/--osm, none for "
        "--scenario",
    )
    b.add_argument(
        "--anti-gridlock",
        choices=["auto", "on", "off"],
        default="auto",
        help="SUMO's gridlock measures (rerouting devices, --max-num-vehicles M, "
        "randomTrips --min-distance); auto = on for --net/--osm, off for --scenario "
        "(the shipped banks)",
    )
    b.add_argument(
        "--strict",
        action="store_true",
        help="refuse a bank that fails the health check (stuck share > 10%%, any "
        "overflow, vehicles off a --vehicles target by > 15%%): exit status 2 and "
        "nothing written (default: warn and write)",
    )
    b.add_argument(
        "--hotspots",
        choices=["default", "none"],
        default="default",
        help="default = 3 time-varying origin/destination hotspots; none = uniform",
    )
    b.add_argument(
        "--min-block-length",
        type=float,
        default=100.0,
        metavar="METRES",
        help="junctions with less incident lane length (m) are not blocks (one vehicle "
        "on a 50 m block is already 0.02 veh/m)",
    )


def _add_generate(sub: Any) -> None:
    """``traces generate``: many procedural banks and their map-set file."""
    g = sub.add_parser(
        "generate",
        help="build many procedural trace banks (grid, spider, random, corridor, motorway) from a seed",
        description=(
            "Draw COUNT road networks, cycling over the families (netgenerate's grid, spider and random "
            "networks; corridors and motorways written for netconvert), with their sizes, lanes, speeds, "
            "junction control, traffic density and BS place drawn from --seed; build each like "
            "'traces build --net' (calibrated, gridlock measures on) and redraw a map that fails its health "
            "check. Writes OUT/FAMILY-III.npz and the map set OUT/maps.toml (jaxmec train --scenario "
            "OUT/maps.toml); maps already in OUT with the same seed and recording are kept. See docs/traces.md."
        ),
        formatter_class=_FMT,
    )
    g.add_argument("-o", "--output", required=True, metavar="DIR", help="folder of the banks and maps.toml")
    g.add_argument("--count", type=int, default=10, metavar="K", help="maps to generate")
    g.add_argument("--seed", type=int, default=0, help="the set's seed (map i of a seed never depends on --count)")
    g.add_argument(
        "--families",
        default=None,
        metavar="F,F,...",
        help="network families, comma-separated, cycled over the maps: grid, spider, random (netgenerate), "
        "corridor, motorway (default: all five, in this order)",
    )
    g.add_argument("--num-seeds", type=int, default=4, metavar="S", help="trace seeds per map (>= 2)")
    g.add_argument("--duration", type=float, default=3600.0, metavar="SECONDS", help="recorded time after the warm-up")
    g.add_argument("--dt", type=float, default=10.0, metavar="SECONDS", help="frame spacing (s)")
    g.add_argument("--warmup", type=float, default=300.0, metavar="SECONDS", help="simulated, not recorded (s)")
    g.add_argument("--max-slots", type=int, default=128, metavar="M", help="vehicle slots per frame")
    g.add_argument("--jobs", type=int, default=1, metavar="J", help="maps built at once (one process each)")
    g.set_defaults(func=cmd_generate)


def _add_info(sub: Any) -> None:
    """``traces info``: a bank's summary and health."""
    i = sub.add_parser(
        "info",
        help="summarise a trace bank",
        formatter_class=_FMT,
        description="Print area, sizes, vehicles present, densities, "
        "short blocks over time and the traffic health (vehicles in the area, "
        "overflow, stuck vehicles; warnings above the limits) of a trace bank; "
        "works for banks of any jaxmec version with schema v1.",
    )
    i.add_argument("trace", metavar="FILE|NAME", help="a .npz file or a shipped trace name (grid10, berlin)")
    i.add_argument(
        "--lam",
        type=float,
        default=0.02,
        metavar="VEH_PER_M",
        help="shortage threshold lambda (veh/m): a block is short when D_k > lambda",
    )
    _add_stuck_flags(i)
    i.set_defaults(func=cmd_info)


def _add_plot(sub: Any) -> None:
    """``traces plot``: roads, density heat map and BS."""
    pl = sub.add_parser(
        "plot",
        help="draw roads, vehicle density and the BS",
        formatter_class=_FMT,
        description="Draw a trace bank: road segments, time-averaged vehicle "
        "density heat map, base station; axes in metres.",
    )
    pl.add_argument("trace", metavar="FILE|NAME", help="a .npz file or a shipped trace name")
    pl.add_argument("-o", "--output", required=True, metavar="OUT.png", help="image to write")
    pl.add_argument("--cell", type=float, default=25.0, metavar="METRES", help="heat-map cell size (m)")
    pl.set_defaults(func=cmd_plot)


def _add_stuck_flags(p: argparse.ArgumentParser) -> None:
    """``--stuck-speed`` / ``--stuck-time``: when a vehicle counts as stuck (health report)."""
    p.add_argument(
        "--stuck-speed",
        type=float,
        default=0.1,
        metavar="M_PER_S",
        help="health: a vehicle slower than this (m/s) stands still",
    )
    p.add_argument(
        "--stuck-time",
        type=float,
        default=300.0,
        metavar="SECONDS",
        help="health: a vehicle standing still at least this long (s) is stuck",
    )


def _command_line(args: argparse.Namespace) -> list[str]:
    """The canonical ``jaxmec traces build`` command line of ``args`` (for the metadata)."""
    cmd = ["jaxmec", "traces", "build"]
    for opt, value in (
        ("--scenario", args.scenario),
        ("--net", args.net),
        ("--routes", args.routes),
        ("--osm", args.osm),
        ("--duration", args.duration),
        ("--dt", args.dt),
        ("--warmup", args.warmup),
        ("--max-slots", args.max_slots),
        ("--margin", args.margin),
        ("--period", args.period),
        ("--vehicles", args.vehicles),
        ("--hotspots", args.hotspots),
        ("--min-block-length", args.min_block_length),
        ("--anti-gridlock", args.anti_gridlock),
    ):
        if value is not None:
            cmd += [opt, f"{value:g}" if isinstance(value, float) else str(value)]
    if args.seeds is not None:
        cmd += ["--seeds", *map(str, args.seeds)]
    if args.num_seeds is not None:
        cmd += ["--num-seeds", str(args.num_seeds)]
    return [*cmd, "-o", str(args.output)]


def _config(args: argparse.Namespace) -> Any:
    from jaxmec.errors import ConfigError
    from jaxmec.traces.build import BuildConfig

    if args.seeds is not None and args.num_seeds is not None:
        raise ConfigError("give --seeds or --num-seeds, not both")
    if args.num_seeds is not None and args.num_seeds < 1:
        raise ConfigError(f"--num-seeds: expected >= 1, got {args.num_seeds}")
    seeds = tuple(args.seeds) if args.seeds else tuple(range(args.num_seeds or 1))
    cfg = BuildConfig(
        scenario=args.scenario,
        net=args.net,
        routes=args.routes,
        osm=args.osm,
        seeds=seeds,
        duration_s=args.duration,
        dt_s=args.dt,
        warmup_s=args.warmup,
        max_slots=args.max_slots,
        margin_m=args.margin,
        insertion_period_s=args.period,
        hotspots=args.hotspots,
        min_block_length_m=args.min_block_length,
        anti_gridlock=args.anti_gridlock,
        command=_command_line(args),
    )
    cfg.validate()
    return cfg


def _check_output(path: str) -> None:
    """ConfigError unless ``-o`` names a ``.npz`` file that can be written (checked before building)."""
    from pathlib import Path

    from jaxmec.errors import ConfigError

    out = Path(path)
    if out.suffix != ".npz":
        raise ConfigError(f"-o/--output: expected a .npz file name, got '{path}'")
    if out.is_dir():
        raise ConfigError(f"-o/--output: '{path}' is a directory, expected a .npz file name")


def cmd_build(args: argparse.Namespace) -> int:
    """``jaxmec traces build``: calibrate (``--vehicles``), build, check health, write."""
    import json
    import sys
    import time
    from pathlib import Path

    from jaxmec.errors import TraceError
    from jaxmec.traces import health
    from jaxmec.traces.build import build
    from jaxmec.traces.calibrate import calibrate_period, default_target
    from jaxmec.traces.io import save
    from jaxmec.traces.summary import format_info

    cfg = _config(args)
    health.check_thresholds(args.stuck_speed, args.stuck_time)
    _check_output(args.output)
    t0 = time.perf_counter()
    target = args.vehicles if args.vehicles is not None else default_target(cfg)
    if target is not None:
        cfg = calibrate_period(cfg, target, progress=not args.no_progress)
    bank = build(cfg, progress=not args.no_progress, workdir=Path(args.keep_work) if args.keep_work else None)
    elapsed = time.perf_counter() - t0
    report = health.assess(bank, args.stuck_speed, args.stuck_time)
    meta = bank.meta
    meta["health"] = report
    bank = dataclasses.replace(bank, meta_json=json.dumps(meta, sort_keys=True))
    problems = health.problems(report, cfg.target_vehicles, cfg.gridlock_measures)
    if problems and args.strict:
        raise TraceError(
            f"--strict: the bank fails the health check, {args.output} not written: " + "; ".join(problems)
        )
    out = save(bank, args.output)
    print(format_info(bank, str(out), stuck_speed_mps=args.stuck_speed, stuck_time_s=args.stuck_time))
    print(f"built in {elapsed:.1f} s ({elapsed / bank.num_seeds:.1f} s per seed); wrote {out}")
    for msg in problems:
        print(f"jaxmec: warning: {out}: {msg} (--strict refuses such a bank)", file=sys.stderr)
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    """``jaxmec traces info``."""
    from jaxmec.errors import ConfigError
    from jaxmec.traces import health
    from jaxmec.traces.io import default_trace_path, load
    from jaxmec.traces.summary import format_info

    if not args.lam > 0:
        raise ConfigError(f"--lam: expected a density > 0 veh/m, got {args.lam}")
    health.check_thresholds(args.stuck_speed, args.stuck_time)
    path = default_trace_path(args.trace)
    print(
        format_info(load(path), str(path), lam=args.lam, stuck_speed_mps=args.stuck_speed, stuck_time_s=args.stuck_time)
    )
    return 0


def cmd_plot(args: argparse.Namespace) -> int:
    """``jaxmec traces plot``."""
    from jaxmec.errors import ConfigError
    from jaxmec.traces.io import load
    from jaxmec.traces.summary import plot_bank

    if args.cell <= 0:
        raise ConfigError(f"--cell: expected > 0 m, got {args.cell}")
    out = plot_bank(load(args.trace), args.output, cell_m=args.cell)
    print(f"wrote {out}")
    return 0


def cmd_generate(args: argparse.Namespace) -> int:
    """``jaxmec traces generate``: build the maps, then print one line per map."""
    import time
    from pathlib import Path

    from jaxmec.traces.generate import GenerateConfig, generate
    from jaxmec.traces.io import load
    from jaxmec.traces.procedural import FAMILIES

    cfg = GenerateConfig(
        count=args.count,
        seed=args.seed,
        families=FAMILIES if args.families is None else tuple(f.strip() for f in args.families.split(",") if f.strip()),
        num_seeds=args.num_seeds,
        duration_s=args.duration,
        dt_s=args.dt,
        warmup_s=args.warmup,
        max_slots=args.max_slots,
        jobs=args.jobs,
    )
    t0 = time.perf_counter()
    entries = generate(cfg, args.output)
    out = Path(args.output)
    print(f"{'map':<18} {'area (m)':>13} {'vehicles':>8} {'blocks':>6}  junctions")
    for e in entries:
        bank = load(out / str(e.path))
        rec = bank.meta["generator"]["recipe"]
        control = rec["junction_type"] + (f" ({rec['tls_type']})" if rec["tls_type"] else "")
        area = f"{bank.area[0]:.0f} x {bank.area[1]:.0f}"
        print(f"{e.path:<18} {area:>13} {bank.meta['health']['in_area_mean']:>8.1f} {bank.num_blocks:>6}  {control}")
    print(f"generated {len(entries)} map(s) in {time.perf_counter() - t0:.0f} s; map set {out / 'maps.toml'}")
    print(f"train across them: jaxmec train --scenario {out / 'maps.toml'}")
    return 0
