"""The shipped ``general`` policy: train it on generated maps, evaluate it on maps it never saw, and the
leave-one-family-out table.

Usage (the one command that reproduces ``jaxmec/experiment/policies/general.policy`` and
``benchmarks/results/general/``)::

    python benchmarks/general_policy.py --work /tmp/general --out benchmarks/results/general \\
        --export jaxmec/experiment/policies/general.policy

Steps, each resumable (a finished run, a built bank or an evaluation file is reused):

1. **Maps.** The training set: ``jaxmec traces generate`` of :data:`TRAIN_COUNT` maps (seed 0, every
   family). The held-out maps, never trained on: one generated map per family from another seed
   (:data:`TEST_SEED`); the networks that ship with SUMO's own package (``sumo/tools/game``: two
   OpenStreetMap extracts of real cities, a real motorway junction, a highway and a motorway ramp), built
   with ``jaxmec traces build --net``; and jaxmec's two shipped maps (grid10 and berlin, a real city).
2. **The general policy.** ``jaxmec train`` on the training set in the metric frame (``env.frame="metric"``:
   an observation that does not depend on the map's size, shape or place) across fleet sizes 3, 5 and 8,
   then ``jaxmec export`` of training seed 0 (fixed in advance: no seed is picked by its results).
3. **Unseen maps.** ``jaxmec eval --run`` of the general run on every held-out map at N = 5 (one replicate
   per training seed; greedy, oracle and BS only on the same episodes), with Welch's test against greedy.
4. **Leave one family out** (``--lofo``): for each family F, a run on the training maps of the other
   families, evaluated on the held-out generated map of family F and on the SUMO-package maps of F's kind.

Writes ``OUT/general.json`` (every evaluation table, the commands, the machine) and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_json  # noqa: E402
from generalisation import cell, finished, run, versus_greedy  # noqa: E402

#: The training set: maps of ``jaxmec traces generate --seed 0`` (every family in turn).
TRAIN_COUNT: int = 20
#: The held-out generated maps' seed (one map per family).
TEST_SEED: int = 99
#: The recording of every built map: trace seeds and seconds (the last seed is the held-out one).
RECORDING: tuple[str, ...] = ("--num-seeds", "3", "--duration", "1800")
#: Vehicles in the area of the SUMO-package maps (about half of the M = 128 slots), halved for a network whose
#: bank fails the health check at that density (``traces build --strict``); a network that fails at both is left
#: out of the held-out maps (the result's ``held_out`` lists the maps that were built).
PACKAGE_VEHICLES: tuple[int, ...] = (64, 32)
#: The SUMO-package networks (``sumo/tools/game/...``) -> (the map's name, its family's kind).
PACKAGE_NETS: dict[str, tuple[str, str]] = {
    "DRT/osm.net.xml": ("osm-city-a", "city"),
    "bs3d/bs.net.xml": ("osm-city-b", "city"),
    "A10KW/osm.net.xml": ("osm-motorway", "motorway"),
    "highway/highway.net.xml": ("highway", "motorway"),
    "ramp/ramp.net.xml": ("ramp", "motorway"),
}
#: Which held-out maps each left-out family is also judged on (besides its generated test map).
FAMILY_KIN: dict[str, tuple[str, ...]] = {
    "grid": ("grid10",),
    "spider": (),
    "random": ("osm-city-a",),
    "corridor": ("ramp",),
    "motorway": ("highway",),
}
#: The general policy's training settings beyond the defaults.
GENERAL_SET: tuple[str, ...] = ('env.frame="metric"', "env.global_size=9")
FLEET_SIZES: str = "3,5,8"


def generate_maps(work: Path, exe: list[str], log: Path) -> None:
    """Generate (or reuse) the training set and the held-out generated maps."""
    for folder, count, seed in (("train", TRAIN_COUNT, 0), ("test", 5, TEST_SEED)):
        out = work / "maps" / folder
        if not (out / "maps.toml").is_file():
            cmd = [*exe, "traces", "generate", "-o", str(out), "--count", str(count), "--seed", str(seed)]
            run([*cmd, *RECORDING, "--jobs", "2"], log)


def held_out_maps(work: Path, exe: list[str], log: Path) -> dict[str, str]:
    """Build (or reuse) the SUMO-package maps; returns every held-out map, name -> scenario (a path or a
    shipped name)."""
    held_out = {p.stem: str(p) for p in sorted((work / "maps" / "test").glob("*.npz"))}
    game = Path(__import__("sumo").__file__).parent / "tools" / "game"
    for net, (name, _) in PACKAGE_NETS.items():
        bank = work / "maps" / "package" / f"{name}.npz"
        cmd = [*exe, "traces", "build", "--net", str(game / net), "-o", str(bank), *RECORDING, "--strict"]
        for vehicles in PACKAGE_VEHICLES:
            if not bank.is_file():
                run([*cmd, "--vehicles", str(vehicles), "--no-progress"], log, refused_ok=True)
        if bank.is_file():
            held_out[name] = str(bank)
        else:
            print(f"{net}: no healthy bank at {PACKAGE_VEHICLES} vehicles (see {log}); left out", flush=True)
    held_out.update({"grid10": "grid10", "berlin": "berlin"})
    return held_out


def sources(held_out: dict[str, str]) -> dict[str, str]:
    """Where each held-out map comes from, in words."""
    package = {name: f"SUMO's `tools/game/{net}`" for net, (name, _) in PACKAGE_NETS.items()}
    shipped = {"grid10": "jaxmec's shipped grid10", "berlin": "jaxmec's shipped berlin (OpenStreetMap)"}
    generated = f"`traces generate --seed {TEST_SEED}`"
    return {n: package.get(n) or shipped.get(n) or f"{generated}, {n.split('-')[0]}" for n in held_out}


def train(
    work: Path,
    label: str,
    maps: list[str],
    budget: tuple[int, int],
    args: argparse.Namespace,
    exe: list[str],
    log: Path,
) -> Path:
    """Train (or resume) run ``label`` on ``maps`` with ``budget = (seeds, env slots per seed)``; returns its
    folder."""
    run_dir = work / label
    if not finished(run_dir):
        resume = ["--resume"] if (run_dir / "config.json").is_file() else ["--overwrite"]
        sets = [x for s in (*GENERAL_SET, *args.set) for x in ("--set", s)]
        cmd = [*exe, "train", "--scenario", ",".join(maps), "--uavs", FLEET_SIZES, "--seeds", str(budget[0])]
        cmd += ["--total-steps", str(budget[1]), "--out", str(run_dir), "--no-progress", *resume, *sets]
        wall = run(cmd, log)
        print(f"trained {label} on {len(maps)} maps in {wall:.0f} s", flush=True)
    return run_dir


def evaluate(
    run_dir: Path, name: str, scenario: str, episodes: int, args: argparse.Namespace, exe: list[str], log: Path
) -> Any:
    """The evaluation table of ``run_dir`` on held-out map ``name`` at N = ``args.uavs``, ``episodes`` per replicate."""
    f = run_dir / f"eval_{name}_n{args.uavs}.json"
    if not f.is_file():
        cmd = [*exe, "eval", "--run", str(run_dir), "--scenario", scenario, "--uavs", str(args.uavs)]
        run([*cmd, "--episodes", str(episodes), "-o", str(f), "--no-log"], log)
    table = json.loads(f.read_text())
    table["trained_minus_greedy_mean_mos"] = versus_greedy(table)
    return table


def row(name: str, table: dict[str, Any]) -> str:
    vs = table["trained_minus_greedy_mean_mos"]
    mark = "yes" if vs["significant"] and vs["diff"] > 0 else "no (below)" if vs["significant"] else "no (n.s.)"
    mos = table["policies"]["trained"]["mean_mos"]
    return (
        f"| {name} | {cell(table, 'trained')} | {cell(table, 'greedy')} | {mos['mean']:.3f} ± {mos['ci95']:.3f} "
        f"| {vs['diff']:+.3f} ± {vs['ci95']:.3f} | {mark} |"
    )


def table_markdown(tables: dict[str, Any], first: str = "map") -> str:
    head = f"| {first} | share of the oracle gain | greedy heuristic | mean MOS | − greedy (MOS) | beats greedy |"
    return "\n".join([head, "|---|---|---|---|---|---|", *(row(n, t) for n, t in tables.items())])


def lofo(work: Path, held_out: dict[str, str], args: argparse.Namespace, exe: list[str], log: Path) -> Any:
    """Leave one family out: per family, a run without its training maps, on its held-out maps."""
    train_maps = sorted((work / "maps" / "train").glob("*.npz"))
    out: dict[str, Any] = {}
    for family, kin in FAMILY_KIN.items():
        keep = [str(p) for p in train_maps if not p.stem.startswith(family + "-")]
        run_dir = train(work, f"without-{family}", keep, (args.lofo_seeds, args.lofo_steps), args, exe, log)
        names = [n for n in held_out if n.startswith(family + "-")] + list(kin)
        out[family] = {n: evaluate(run_dir, n, held_out[n], args.lofo_episodes, args, exe, log) for n in names}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", required=True, help="folder of the maps, runs, evaluation files and log")
    ap.add_argument("--out", required=True, help="folder of general.json")
    ap.add_argument("--export", default=None, metavar="FILE", help="write training seed 0's policy here")
    ap.add_argument("--seeds", type=int, default=4, help="training seeds of the general run (default 4)")
    ap.add_argument("--total-steps", type=int, default=6_000_000, help="env slots per seed (default 6000000)")
    ap.add_argument("--lofo", action="store_true", help="also the leave-one-family-out runs")
    ap.add_argument("--lofo-seeds", type=int, default=2, help="training seeds of each left-out run (default 2)")
    ap.add_argument("--lofo-steps", type=int, default=1_500_000, help="env slots per seed of each (default 1500000)")
    ap.add_argument("--lofo-episodes", type=int, default=16, help="their evaluation episodes (default 16)")
    ap.add_argument("--uavs", type=int, default=5, help="N of the evaluations (default 5)")
    ap.add_argument("--episodes", type=int, default=32, help="evaluation episodes per replicate (default 32)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="more training overrides")
    args = ap.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "log.txt"
    exe = [str(Path(sys.executable).parent / "jaxmec")]
    generate_maps(work, exe, log)
    train_maps = [str(p) for p in sorted((work / "maps" / "train").glob("*.npz"))]
    run_dir = train(work, "general", train_maps, (args.seeds, args.total_steps), args, exe, log)
    if args.export:
        run([*exe, "export", "--run", str(run_dir), "-o", args.export, "--train-seed", "0", "--overwrite"], log)
    held_out = held_out_maps(work, exe, log)
    unseen = {n: evaluate(run_dir, n, s, args.episodes, args, exe, log) for n, s in held_out.items()}
    print(table_markdown(unseen))
    result: dict[str, Any] = {
        "benchmark": "general_policy",
        "machine": machine_info(),
        "command": shlex.join([sys.executable, *sys.argv]),
        "train_maps": train_maps,
        "held_out": held_out,
        "held_out_source": sources(held_out),
        "settings": {"set": [*GENERAL_SET, *args.set], "fleet_sizes": FLEET_SIZES, "seeds": args.seeds},
        "lofo_budget": {"seeds": args.lofo_seeds, "total_steps": args.lofo_steps, "episodes": args.lofo_episodes}
        if args.lofo
        else None,
        "total_steps": args.total_steps,
        "uavs": args.uavs,
        "episodes": args.episodes,
        "unseen": unseen,
    }
    if args.lofo:
        result["lofo"] = lofo(work, held_out, args, exe, log)
        for family, tables in result["lofo"].items():
            print(f"\nwithout {family}:\n" + table_markdown(tables))
    write_json(Path(args.out) / "general.json", result)


if __name__ == "__main__":
    main()
