"""Generalisation across maps: train on each map and on mixes of maps, evaluate every run on every map.

Usage::

    bash benchmarks/generated_maps.sh /tmp/maps          # two banks from netgenerate networks
    python benchmarks/generalisation.py --work /tmp/gen --out benchmarks/results/generalisation.json \\
        --map grid10 --map berlin --map spider=/tmp/maps/spider.npz --map rand=/tmp/maps/rand.npz

Runs, all with the same training config (the defaults plus ``--set``, ``--seeds`` seeds, ``--total-steps``):

* ``single``: one run per map, trained on that map alone;
* ``loo``: one run per map ``m``, trained on the mix of every *other* map (``--scenario a,b,c``), so ``m``
  is a map it never saw (leave-one-map-out);
* ``all`` (with ``--plans single,loo,all``): one run on the mix of every map.

Every run is evaluated on every map with ``jaxmec eval --run RUN --scenario MAP`` (that map's held-out trace
seeds, the same episodes for every policy and run, one replicate per training seed, 95% Student-t CIs),
which also plays the greedy heuristic, the oracle and BS only on those episodes. The result JSON holds every
evaluation table; the printed Markdown table gives each run's share of the oracle gain per map (``*``: a
map the run never trained on; ``(>g)``/``(<g)``: the trained policy's mean MOS is significantly above/below
the greedy heuristic's, Welch 95%) beside the greedy heuristic's. Work is resumable: a finished run and an
existing evaluation file are reused, so a killed job is restarted with the same command.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine_info, write_json  # noqa: E402

from jaxmec.agents.oracle import share_of_oracle_gain  # noqa: E402
from jaxmec.experiment.stats import mean_ci, welch  # noqa: E402


def parse_maps(items: list[str]) -> dict[str, str]:
    """``["grid10", "spider=/x/spider.npz"]`` -> ``{"grid10": "grid10", "spider": "/x/spider.npz"}``."""
    maps: dict[str, str] = {}
    for item in items:
        name, _, path = item.partition("=")
        if not name or name in maps:
            raise SystemExit(f"--map: expected distinct NAME or NAME=PATH entries, got {item!r}")
        maps[name] = path or name
    if len(maps) < 2:
        raise SystemExit("--map: give at least two maps")
    return maps


def training_sets(maps: dict[str, str], plans: list[str], loo: list[str] | None = None) -> dict[str, list[str]]:
    """Run label -> the map names it trains on (``loo``: the maps left out in turn; default every map)."""
    runs: dict[str, list[str]] = {}
    names = list(maps)
    if "single" in plans:
        runs.update({f"only-{m}": [m] for m in names})
    if "loo" in plans:
        runs.update({f"all-but-{m}": [n for n in names if n != m] for m in (loo or names)})
    if "all" in plans:
        runs["all"] = names
    return runs


def run(cmd: list[str], log: Path, refused_ok: bool = False) -> float:
    """Run a jaxmec command (stdout/stderr to ``log``); returns its wall time (s); exits on failure (but not on
    exit status 2, a refusal such as ``traces build --strict``'s, when ``refused_ok``)."""
    t0 = time.perf_counter()
    with log.open("a") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT)
    if rc != 0 and not (refused_ok and rc == 2):
        raise SystemExit(f"command failed (rc {rc}), see {log}: {' '.join(cmd)}")
    return time.perf_counter() - t0


def finished(run_dir: Path) -> bool:
    try:
        return json.loads((run_dir / "run.json").read_text()).get("status") == "finished"
    except (OSError, ValueError):
        return False


def add_shares(table: dict[str, Any], ref: dict[str, Any]) -> None:
    """Add ``share_of_oracle_gain`` to ``table``'s rows from ``ref``'s oracle and BS-only replicates, and
    ``ref``'s reference rows (greedy, random, static, oracle, BS only: the same episodes)."""
    for k in ("seed", "episodes_per_replicate", "held_out_trace_seeds", "evaluated_on"):
        if table.get(k) != ref.get(k):
            raise SystemExit(f"evaluations differ in {k}: {table.get(k)!r} vs {ref.get(k)!r}; cannot share the oracle")
    o = [r["mean_mos"] for r in ref["policies"]["oracle"]["replicates"]]
    b = [r["mean_mos"] for r in ref["policies"]["bs_only"]["replicates"]]
    for row in table["policies"].values():
        reps = row["replicates"]
        if len(reps) > len(o):
            raise SystemExit(f"{len(reps)} replicates but only {len(o)} oracle replicates")
        row["share_of_oracle_gain"] = mean_ci(
            [share_of_oracle_gain(r["mean_mos"], b[i], o[i]) for i, r in enumerate(reps)]
        )
    for name, row in ref["policies"].items():
        table["policies"].setdefault(name, row)


def versus_greedy(table: dict[str, Any]) -> dict[str, float]:
    """Welch's difference of the trained policy's and the greedy heuristic's mean MOS on the same episodes."""
    mos = lambda name: [r["mean_mos"] for r in table["policies"][name]["replicates"]]  # noqa: E731
    return welch(mos("trained"), mos("greedy"))


def cell(table: dict[str, Any], policy: str, metric: str = "share_of_oracle_gain") -> str:
    r = table["policies"][policy][metric]
    return f"{r['mean']:.2f} ± {r['ci95']:.2f}"


def markdown(maps: dict[str, str], runs: dict[str, list[str]], evals: dict[str, dict[str, Any]]) -> str:
    """Rows: runs (and the greedy heuristic); columns: evaluation maps; cells: share of the oracle gain."""
    names = list(maps)
    lines = ["| trained on | " + " | ".join(names) + " |", "|---|" + "---|" * len(names)]
    for label, train_maps in runs.items():
        cells = []
        for m in names:
            e = evals[label][m]
            star = "" if m in train_maps else "*"
            e["trained_minus_greedy_mean_mos"] = vs = versus_greedy(e)
            mark = " (>g)" if vs["significant"] and vs["diff"] > 0 else " (<g)" if vs["significant"] else ""
            cells.append(f"{cell(e, 'trained')}{star}{mark}")
        lines.append(f"| {' + '.join(train_maps)} | " + " | ".join(cells) + " |")
    first = next(iter(runs))
    lines.append("| greedy heuristic | " + " | ".join(cell(evals[first][m], "greedy") for m in names) + " |")
    lines.append(
        "| mean MOS: oracle / BS only | "
        + " | ".join(
            f"{evals[first][m]['policies']['oracle']['mean_mos']['mean']:.3f} / "
            f"{evals[first][m]['policies']['bs_only']['mean_mos']['mean']:.3f}"
            for m in names
        )
        + " |"
    )
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--map",
        action="append",
        required=True,
        metavar="NAME[=PATH]",
        help="a map: a shipped name, or NAME=PATH of a bank (repeat; at least two)",
    )
    ap.add_argument("--plans", default="single,loo", help="comma-separated: single, loo, all (default single,loo)")
    ap.add_argument(
        "--loo", default=None, metavar="A,B", help="with plan loo: the maps left out in turn (default every map)"
    )
    ap.add_argument("--work", required=True, help="folder of the run folders, evaluation files and logs")
    ap.add_argument("--out", required=True, help="result JSON")
    ap.add_argument("--algo", default="magcdrl", help="algorithm (default magcdrl)")
    ap.add_argument("--seeds", type=int, default=4, help="training seeds per run (default 4)")
    ap.add_argument("--total-steps", type=int, default=400_000, help="env slots per seed (default 400000)")
    ap.add_argument("--episodes", type=int, default=32, help="evaluation episodes per replicate (default 32)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="training config overrides")
    args = ap.parse_args()
    maps = parse_maps(args.map)
    plans = [p.strip() for p in args.plans.split(",") if p.strip()]
    if not plans or set(plans) - {"single", "loo", "all"}:
        raise SystemExit(f"--plans: expected some of single, loo, all; got {args.plans!r}")
    loo = [m.strip() for m in args.loo.split(",") if m.strip()] if args.loo else None
    if loo and set(loo) - set(maps):
        raise SystemExit(f"--loo: expected names among {', '.join(maps)}; got {args.loo!r}")
    runs = training_sets(maps, plans, loo)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    log = work / "log.txt"
    exe = [str(Path(sys.executable).parent / "jaxmec")]  # the console script of this environment
    walls: dict[str, Any] = {}
    evals: dict[str, dict[str, Any]] = {}
    references: dict[str, dict[str, Any]] = {}
    for label, train_maps in runs.items():
        run_dir = work / label
        if not finished(run_dir):
            resume = ["--resume"] if (run_dir / "config.json").is_file() else ["--overwrite"]
            cmd = [
                *exe,
                "train",
                "--algo",
                args.algo,
                "--scenario",
                ",".join(maps[m] for m in train_maps),
                "--seeds",
                str(args.seeds),
                "--total-steps",
                str(args.total_steps),
                "--out",
                str(run_dir),
                "--no-progress",
                *resume,
                *[x for s in args.set for x in ("--set", s)],
            ]
            walls[f"train {label}"] = round(run(cmd, log), 1)
            print(f"trained {label} on {'+'.join(train_maps)} in {walls[f'train {label}']} s", flush=True)
        evals[label] = {}
        for m, path in maps.items():
            # The first run evaluated on a map plays the references and the oracle there; the others play
            # only the trained policy on the same episodes (same --seed, same held-out seeds), and their
            # shares of the oracle gain are taken against those replicates (replicate r = the same draws).
            full = m not in references
            f = work / f"eval_{label}_on_{m}.json"
            if not f.is_file():
                cmd = [
                    *exe,
                    "eval",
                    "--run",
                    str(run_dir),
                    "--scenario",
                    path,
                    "--episodes",
                    str(args.episodes),
                    "-o",
                    str(f),
                    "--no-log",
                    *([] if full else ["--no-references", "--no-oracle"]),
                ]
                walls[f"eval {label} on {m}"] = round(run(cmd, log), 1)
            table = json.loads(f.read_text())
            if full:
                references[m] = table
            else:
                add_shares(table, references[m])
            evals[label][m] = table
    table = markdown(maps, runs, evals)
    print(table)
    write_json(
        Path(args.out),
        {
            "benchmark": "generalisation",
            "machine": machine_info(),
            "maps": maps,
            "runs": runs,
            "algo": args.algo,
            "seeds": args.seeds,
            "total_steps": args.total_steps,
            "episodes": args.episodes,
            "set": args.set,
            "wall_s": walls,
            "table_markdown": table,
            "evaluations": evals,
        },
    )


if __name__ == "__main__":
    main()
