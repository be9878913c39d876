"""Shared helpers of the benchmark scripts: machine description and result files."""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any


def machine_info() -> dict[str, Any]:
    """CPU model (family / model, vector extensions), core count, memory, OS, Python and library versions."""
    from jaxmec.experiment.machine import cpu_details

    cpu = cpu_details()
    mem_gib = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem_gib = round(int(line.split()[1]) / 2**20, 1)
    except OSError:
        pass
    versions: dict[str, str] = {"python": sys.version.split()[0]}
    for mod in ("jax", "jaxlib", "flax", "optax", "numpy", "libsumo", "torch"):
        try:
            versions[mod] = __import__(mod).__version__
        except Exception:  # noqa: BLE001 - optional packages
            continue
    import jax

    return {
        **cpu,
        "memory_gib": mem_gib,
        "platform": platform.platform(),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        # Other processes compete for the 2 cores on shared machines: say how busy it was.
        "load_average_1_5_15min": [round(x, 2) for x in os.getloadavg()],
        "versions": versions,
        "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


def peak_rss_mib() -> float:
    """Peak resident set size of this process so far (MiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def timed(fn: Callable[[], Any], repeats: int = 3) -> tuple[float, list[float]]:
    """Median wall time (s) of ``fn()`` over ``repeats`` calls, and all times."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def write_json(path: str | os.PathLike[str], payload: dict[str, Any]) -> Path:
    """Write ``payload`` as pretty JSON atomically (temp file + rename)."""
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(out.suffix + ".tmp")
    tmp.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, out)
    return out


def print_table(rows: list[dict[str, Any]], columns: list[str]) -> None:
    """Print ``rows`` as an aligned text table with the given columns."""
    cells = [[str(r.get(c, "")) for c in columns] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(columns)]
    print("  ".join(c.ljust(w) for c, w in zip(columns, widths, strict=True)))
    print("  ".join("-" * w for w in widths))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))


def traced_with(module: Any, name: str, value: Any, build: Callable[[], Any]) -> Any:
    """``build()`` with ``module.name`` bound to ``value``, restored after: an in-process A/B baseline.

    A jitted program reads module-level functions when it is traced, so ``build`` must trace (compile) its
    programs itself, and each form needs functions of its own (``jax.jit`` caches traces by function).
    """
    saved = getattr(module, name)
    setattr(module, name, value)
    try:
        return build()
    finally:
        setattr(module, name, saved)


def seconds_per_call(fn: Callable[[Any], Any]) -> Callable[[int], float]:
    """``run(seed) -> seconds`` of one blocking call ``fn(jax.random.PRNGKey(seed))``: an :func:`interleaved_rows`
    case."""
    import jax

    def run(seed: int) -> float:
        t0 = time.perf_counter()
        jax.block_until_ready(fn(jax.random.PRNGKey(seed)))
        return time.perf_counter() - t0

    return run


def compiled_case(module: Any, name: str, value: Any, fn: Callable[[Any], Any]) -> Callable[[int], float]:
    """:func:`seconds_per_call` of ``jax.jit(fn)``, compiled (by one call) while ``module.name`` is bound to
    ``value`` (:func:`traced_with`); ``fn`` must be a fresh function per ``value`` (``jax.jit`` caches traces
    by function)."""
    import jax

    def build() -> Any:
        jitted = jax.jit(fn)
        jax.block_until_ready(jitted(jax.random.PRNGKey(0)))
        return jitted

    return seconds_per_call(traced_with(module, name, value, build))


def training_chunk_rows(
    time_chunk: Callable[[Any], dict[str, Any]],
    config: Any,
    overrides: dict[str, Any],
    module: Any,
    name: str,
    forms: dict[str, Any],
    num_uavs: int,
    rounds: int,
    part: str,
) -> list[dict[str, Any]]:
    """:func:`interleaved_training_rows` with each row's ``overrides`` (the config's) recorded."""
    return [
        {**row, "overrides": overrides}
        for row in interleaved_training_rows(time_chunk, config, module, name, forms, num_uavs, rounds, part)
    ]


def finish_ab(
    benchmark: str,
    rows: list[dict[str, Any]],
    baseline_case: str,
    ratio_key: str,
    out: str,
    rounds: int,
    load_before: tuple[float, float, float],
) -> None:
    """Each row's ``sps_median`` over the ``baseline_case`` row's at the same ``part`` and ``num_uavs`` (as
    ``ratio_key``), printed as a table and written with the machine and load to ``out``."""
    for row in rows:
        ref = next(
            r
            for r in rows
            if r["part"] == row["part"] and r["num_uavs"] == row["num_uavs"] and r["case"] == baseline_case
        )
        row[ratio_key] = row["sps_median"] / ref["sps_median"]
    pw = max(len(r["part"]) for r in rows)
    cw = max(len(r["case"]) for r in rows)
    print(f"\n{'part':<{pw}} {'N':>3}  {'case':<{cw}} {'env-steps/s':>12} {ratio_key:>12}")
    for row in rows:
        print(
            f"{row['part']:<{pw}} {row['num_uavs']:>3}  {row['case']:<{cw}} {row['sps_median']:>12,.0f} "
            f"{row[ratio_key]:>12.2f}"
        )
    write_json(
        out,
        {
            "benchmark": benchmark,
            "command": " ".join(sys.argv),
            "rows": rows,
            "rounds": rounds,
            "machine": machine_info(),
            "load_average_before": load_before,
            "load_average_after": os.getloadavg(),
        },
    )
    print(f"wrote {out}")


def ab_arguments(doc: str, out: str, rows_help: str, batch: int = 256) -> Any:
    """The command line of an in-process A/B benchmark: ``--uavs --rounds --batch --no-train --out``."""
    ap = argparse.ArgumentParser(description=doc.splitlines()[0])
    ap.add_argument("--uavs", default="5,10", help="N values (default 5,10)")
    ap.add_argument("--rounds", type=int, default=3, help="interleaved rounds (default 3)")
    ap.add_argument("--batch", type=int, default=batch, help=f"envs of the {rows_help} (default {batch})")
    ap.add_argument("--no-train", action="store_true", help=f"the {rows_help} only")
    ap.add_argument("--out", default=out)
    args = ap.parse_args()
    args.uavs = [int(x) for x in args.uavs.split(",") if x.strip()]
    return args


def interleaved_rows(
    cases: dict[tuple[str, str], Callable[[int], float]], num_uavs: int, envs_slots: int, rounds: int
) -> list[dict[str, Any]]:
    """Time every ``(part, case) -> run(seed) -> seconds`` once per round, the cases interleaved within each
    round; one result row per case (``envs_slots`` env-steps per run), printed as it is made."""
    secs: dict[tuple[str, str], list[float]] = {k: [] for k in cases}
    for r in range(rounds):
        for key, run in cases.items():
            secs[key].append(run(r + 1))
    rows = []
    for (part, case), s in secs.items():
        sps = [envs_slots / x for x in s]
        rows.append(
            {
                "part": part,
                "num_uavs": num_uavs,
                "case": case,
                "sps_rounds": sps,
                "sps_median": float(statistics.median(sps)),
                "us_per_env_step": statistics.median(s) / envs_slots * 1e6,
            }
        )
        print(
            f"{part:<16} N = {num_uavs:>2}  {case:<26} {rows[-1]['sps_median']:>10,.0f} env-steps/s "
            f"({rows[-1]['us_per_env_step']:.2f} us)",
            flush=True,
        )
    return rows


def interleaved_training_rows(
    time_chunk: Callable[[Any], dict[str, Any]],
    config: Any,
    module: Any,
    name: str,
    forms: dict[str, Any],
    num_uavs: int,
    rounds: int,
    part: str,
    case_prefix: str = "",
) -> list[dict[str, Any]]:
    """The training chunk (``time_chunk(config)``'s ``sps``) with ``module.name`` bound to each of ``forms`` in
    turn, the forms interleaved within each of ``rounds`` rounds; one row per form."""
    sps: dict[str, list[float]] = {k: [] for k in forms}
    for r in range(rounds):
        for label, form in forms.items():
            sps[label].append(traced_with(module, name, form, lambda: time_chunk(config))["sps"])
            print(f"{part} N = {num_uavs:>2}  round {r}  {label:<18} {sps[label][-1]:>10,.0f} env-steps/s", flush=True)
    return [
        {
            "part": part,
            "num_uavs": num_uavs,
            "case": case_prefix + label,
            "sps_rounds": s,
            "sps_median": float(statistics.median(s)),
        }
        for label, s in sps.items()
    ]


def run_ab(
    benchmark: str,
    doc: str,
    out: str,
    rows_help: str,
    env_cases: Callable[[int, int], dict[tuple[str, str], Callable[[int], float]]],
    slots: int,
    train_rows: Callable[[int, int], list[dict[str, Any]]],
    baseline_case: str,
    ratio_key: str,
    batch: int = 256,
) -> None:
    """An in-process A/B benchmark's whole run: parse :func:`ab_arguments`; for each ``N``, time
    ``env_cases(N, batch)`` (:func:`interleaved_rows`, ``batch * slots`` env-steps per run), then unless
    ``--no-train`` add ``train_rows(N, rounds)``; :func:`finish_ab` against ``baseline_case``. ``batch``: the
    default ``--batch``."""
    args = ab_arguments(doc, out, rows_help, batch)
    load_before = os.getloadavg()
    rows: list[dict[str, Any]] = []
    for n in args.uavs:
        rows += [
            {**row, "B": args.batch}
            for row in interleaved_rows(env_cases(n, args.batch), n, args.batch * slots, args.rounds)
        ]
    if not args.no_train:
        for n in args.uavs:
            rows += train_rows(n, args.rounds)
    finish_ab(benchmark, rows, baseline_case, ratio_key, args.out, args.rounds, load_before)
