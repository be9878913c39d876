"""``jaxmec traces generate``: many procedural trace banks from one seed, each passing the health check.

Map ``i`` of a generated set has the family ``families[i % len(families)]`` and is drawn from the RNG
``numpy.random.default_rng((seed, FAMILIES.index(family), i, attempt))``
(:func:`jaxmec.traces.procedural.draw_recipe`), so the maps of a seed never depend on how many are generated
(``--count 5`` gives the first five maps of ``--count 20``) nor on the order they are built in. Each map is
built like ``jaxmec traces build --net``: the insertion period calibrated for the recipe's vehicles, SUMO's
gridlock measures on, one SUMO run per trace seed; then the BS is moved to the recipe's place. A map that fails
its calibration or health check is drawn again (``attempt + 1``, at most :data:`MAX_ATTEMPTS`); the attempt is
recorded in ``meta.generator``. The folder gets one ``FAMILY-III.npz`` per map and the map-set file
``maps.toml`` (:mod:`jaxmec.traces.mapset`); a map already there with the same generator record is kept, so
an interrupted run continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import shutil
import sys
import tempfile
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

import jaxmec
from jaxmec.errors import ConfigError, SumoError, TraceError
from jaxmec.traces import health, procedural
from jaxmec.traces.build import BuildConfig, build
from jaxmec.traces.calibrate import calibrate_period
from jaxmec.traces.io import load, save
from jaxmec.traces.mapset import (
    GENERATOR_VERSION,
    MapEntry,
    generated_file,
    generated_folder,
    generated_paths,
    parse_generated,
    write_map_set,
)
from jaxmec.traces.schema import TraceBank

#: Draws per map before the generator gives up (a calibration or health failure draws the map again).
MAX_ATTEMPTS: int = 4
#: Calibration tolerance of a generated map: its target is itself a random draw, so 10% is close enough (the
#: health check still holds the bank to 15%).
CALIBRATION_TOLERANCE: float = 0.10


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What ``jaxmec traces generate`` builds (every field checked by :meth:`validate`, naming its flag).

    Attributes:
      count: maps in the set (``--count``).
      seed: the set's seed (``--seed``).
      families: the network families, cycled over the maps (``--families``; :data:`procedural.FAMILIES`).
      num_seeds: trace seeds per map (``--num-seeds``; at least 2, so training can hold one out).
      duration_s, dt_s, warmup_s: the recording (``--duration``, ``--dt``, ``--warmup``), as ``traces build``.
      max_slots: ``M``, vehicle slots per frame (``--max-slots``).
      jobs: maps built at once, one process each (``--jobs``).
    """

    count: int = 10
    seed: int = 0
    families: tuple[str, ...] = procedural.FAMILIES
    num_seeds: int = 4
    duration_s: float = 3600.0
    dt_s: float = 10.0
    warmup_s: float = 300.0
    max_slots: int = 128
    jobs: int = 1

    def validate(self) -> None:
        """Raise ConfigError naming the first flag out of range."""
        checks = (
            ("--count", self.count, 1, 10_000),
            ("--seed", self.seed, 0, 2**31 - 1),
            ("--num-seeds", self.num_seeds, 2, 64),
            ("--max-slots", self.max_slots, 8, 4096),
            ("--jobs", self.jobs, 1, 64),
        )
        for flag, value, lo, hi in checks:
            if not isinstance(value, int) or not lo <= value <= hi:
                raise ConfigError(f"{flag}: expected an integer in [{lo}, {hi}], got {value!r}")
        unknown = [f for f in self.families if f not in procedural.FAMILIES]
        if not self.families or unknown or len(set(self.families)) < len(self.families):
            raise ConfigError(
                f"--families: expected distinct names among {', '.join(procedural.FAMILIES)}, "
                f"got {','.join(self.families) or '(none)'}"
            )
        self.build_config(Path("net.net.xml"), 0.5).validate()  # --duration, --dt, --warmup as traces build

    def family(self, index: int) -> str:
        """The family of map ``index``."""
        return self.families[index % len(self.families)]

    def build_config(self, net: Path, vehicles_fraction: float) -> BuildConfig:
        """The ``traces build --net`` configuration of one map (gridlock measures on)."""
        return BuildConfig(
            scenario=None,
            net=str(net),
            seeds=tuple(range(self.num_seeds)),
            duration_s=float(self.duration_s),
            dt_s=float(self.dt_s),
            warmup_s=float(self.warmup_s),
            max_slots=self.max_slots,
            anti_gridlock="on",
            target_vehicles=round(vehicles_fraction * self.max_slots, 1),
        )

    def record(self, index: int) -> dict[str, Any]:
        """What makes map ``index`` the same map: its ``meta.generator`` less the attempt, recipe and network."""
        recording = {"num_seeds": self.num_seeds, "duration_s": float(self.duration_s), "dt_s": float(self.dt_s)}
        recording |= {"warmup_s": float(self.warmup_s), "max_slots": self.max_slots}
        ident = {"version": GENERATOR_VERSION, "seed": self.seed, "index": index, "family": self.family(index)}
        return {**ident, "recording": recording}


def _attempt(cfg: GenerateConfig, index: int, attempt: int, work: Path) -> TraceBank:
    """One draw of map ``index``: recipe, network, calibration, build, health, BS; TraceError if unhealthy."""
    family = cfg.family(index)
    rng = np.random.default_rng((cfg.seed, procedural.FAMILIES.index(family), index, attempt))
    recipe = procedural.draw_recipe(family, rng)
    net = work / f"{family}-{index:03d}.net.xml"
    tool = procedural.write_network(recipe, net)
    bcfg = cfg.build_config(net, recipe.vehicles_fraction)
    bcfg = calibrate_period(bcfg, bcfg.target_vehicles or 1.0, progress=False, tolerance=CALIBRATION_TOLERANCE)
    bank = build(bcfg, progress=False, workdir=work / "build")
    found = health.problems(bank.meta["health"], bcfg.target_vehicles, True)
    if found:
        raise TraceError("; ".join(found))
    area = np.asarray(bank.area, np.float64)
    bs = (np.asarray(recipe.bs_fraction) * area).astype(np.float32)
    meta = bank.meta
    meta["generator"] = {**cfg.record(index), "attempt": attempt, "recipe": recipe.to_json(), "network": tool}
    meta["scenario"] = f"generated:{family}"
    return dataclasses.replace(bank, bs_position=bs, meta_json=json.dumps(meta, sort_keys=True))


def build_map(cfg: GenerateConfig, index: int) -> TraceBank:
    """Map ``index`` of ``cfg``'s set (drawn again on a failed calibration or health check).

    Raises TraceError naming the map and every attempt's problem after :data:`MAX_ATTEMPTS` draws."""
    failures = []
    for attempt in range(MAX_ATTEMPTS):
        work = Path(tempfile.mkdtemp(prefix="jaxmec-generate-"))
        try:
            return _attempt(cfg, index, attempt, work)
        except (TraceError, SumoError) as exc:
            failures.append(f"attempt {attempt}: {str(exc).splitlines()[0]}")
            if attempt + 1 < MAX_ATTEMPTS:
                note = f"  map {index} ({cfg.family(index)}): {failures[-1]}; drawing again"
                print(note, file=sys.stderr, flush=True)
        finally:
            shutil.rmtree(work, ignore_errors=True)
    raise TraceError(
        f"generated map {index} ({cfg.family(index)}, seed {cfg.seed}): no healthy bank in {MAX_ATTEMPTS} draws: "
        + "; ".join(failures)
    )


def _is_current(path: Path, cfg: GenerateConfig, index: int) -> bool:
    """Whether ``path`` holds map ``index`` of ``cfg`` already (a readable bank with the same generator record)."""
    if not path.is_file():
        return False
    try:
        meta = load(path).meta.get("generator", {})
    except TraceError:
        return False
    return {k: meta.get(k) for k in ("version", "seed", "index", "family", "recording")} == cfg.record(index)


def _build_and_save(cfg: GenerateConfig, index: int, path: str) -> str:
    save(build_map(cfg, index), path)
    return path


def generate(cfg: GenerateConfig, out: str | Path, log: Callable[[str], None] | None = None) -> list[MapEntry]:
    """Build ``cfg``'s maps into folder ``out`` (kept if already there) and write ``out/maps.toml``.

    Returns the map set's entries. Raises ConfigError for an option out of range (before anything is written),
    TraceError naming a map that found no healthy bank."""
    cfg.validate()
    log = log or (lambda s: print(s, file=sys.stderr, flush=True))
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"-o/--output: {out} exists and is not a folder")
    paths = [out / generated_file(cfg.family(i), i) for i in range(cfg.count)]
    todo = [i for i, p in enumerate(paths) if not _is_current(p, cfg, i)]
    log(f"jaxmec traces generate: {cfg.count - len(todo)} of {cfg.count} map(s) already in {out}; building {len(todo)}")
    out.mkdir(parents=True, exist_ok=True)
    if cfg.jobs == 1 or len(todo) <= 1:
        for i in todo:
            _build_and_save(cfg, i, str(paths[i]))
            log(f"  {paths[i].name}: done")
    else:
        with ProcessPoolExecutor(cfg.jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for path in pool.map(_build_and_save, [cfg] * len(todo), todo, [str(paths[i]) for i in todo]):
                log(f"  {Path(path).name}: done")
    entries = [MapEntry(path=p.name, family=cfg.family(i)) for i, p in enumerate(paths)]
    write_map_set(out / "maps.toml", entries, comment=f"jaxmec traces generate (jaxmec {jaxmec.__version__}): {cfg}")
    return entries


def materialise(parts: list[str], log: Callable[[str], None] | None = None) -> None:
    """Build the missing maps of every ``generated:K[:SEED]`` scenario part into the map cache
    (:func:`jaxmec.traces.mapset.generated_folder`); other parts need nothing."""
    for part in parts:
        generated = parse_generated(part)
        if generated is None:
            continue
        count, seed = generated
        if all(Path(p).is_file() for p in generated_paths(count, seed)):
            continue
        generate(GenerateConfig(count=count, seed=seed), generated_folder(seed), log)
