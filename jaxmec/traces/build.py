"""Build a trace bank: network -> trips -> libsumo runs (one per seed) -> TraceBank.

Everything is seeded (randomTrips ``--seed 1000*seed+period``, SUMO ``--seed seed``)
and no wall-clock time is stored, so the same configuration always gives the same
arrays; :func:`save` writes them byte-for-byte identically as well.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

import jaxmec
from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces import demand, gridlock, health, network
from jaxmec.traces.inputs import plain_or_gzip
from jaxmec.traces.schema import SCHEMA_VERSION, TraceBank
from jaxmec.traces.simulate import SeedArrays, simulate_seed, sumo_command
from jaxmec.traces.sumo_tools import sha256_file, sha256_net_body, sumo_version

#: Built-in scenarios -> their default insertion period (s between trip departures),
#: tuned so that about 100 vehicles are present on average (docs/traces.md).
SCENARIO_PERIODS: dict[str, float] = {"grid10": 0.95, "berlin": 2.0}
#: Values of ``BuildConfig.anti_gridlock`` (``--anti-gridlock``).
ANTI_GRIDLOCK_CHOICES: tuple[str, ...] = ("auto", "on", "off")
#: What a field added after the first banks means when a bank's ``meta.config`` lacks it:
#: the behaviour of the jaxmec that wrote such a bank (so ``config_from_meta`` rebuilds it).
LEGACY_CONFIG: dict[str, Any] = {"anti_gridlock": "off", "target_vehicles": None}


@dataclass(frozen=True)
class BuildConfig:
    """Everything that determines a trace bank (all times in s, lengths in m).

    Exactly one network source: ``scenario`` (``grid10``/``berlin``), ``net`` (a
    ``.net.xml``, optionally with ``routes``) or ``osm`` (imported with netconvert).
    ``grid_size`` (junctions per side), ``grid_spacing_m`` and ``grid_speed_mps`` shape
    ``grid*`` scenarios; ``window_m`` is the side of the Berlin crop.

    ``anti_gridlock`` (``auto``/``on``/``off``) switches SUMO's gridlock measures
    (:mod:`jaxmec.traces.gridlock`); ``auto`` means on for ``net``/``osm`` and off for the
    built-in scenarios. ``target_vehicles`` records the ``--vehicles`` target the period was
    calibrated for (:mod:`jaxmec.traces.calibrate`), ``calibration`` the pilot runs
    ``((period_s, vehicles), ...)``; neither changes what is simulated.
    """

    scenario: str | None = "grid10"
    net: str | None = None
    routes: str | None = None
    osm: str | None = None
    seeds: tuple[int, ...] = (0,)
    duration_s: float = 3600.0
    dt_s: float = 10.0
    warmup_s: float = 300.0
    max_slots: int = 128
    margin_m: float = 50.0
    insertion_period_s: float | None = None
    hotspots: str = "default"
    min_block_length_m: float = 100.0
    grid_size: int = 10
    grid_spacing_m: float = 100.0
    grid_speed_mps: float = 16.67
    window_m: float = 1500.0
    anti_gridlock: str = "auto"
    target_vehicles: float | None = None
    command: list[str] = field(default_factory=list, compare=False)
    calibration: tuple[tuple[float, float], ...] = field(default=(), compare=False)

    def validate(self) -> None:
        """Raise ConfigError naming the first invalid field."""
        sources = [s for s in (self.scenario, self.net, self.osm) if s]
        if len(sources) != 1:
            raise ConfigError(f"exactly one of --scenario, --net, --osm must be given, got {len(sources)}")
        if self.scenario and self.scenario not in SCENARIO_PERIODS:
            raise ConfigError(f"scenario: unknown '{self.scenario}', expected one of {', '.join(SCENARIO_PERIODS)}")
        if self.routes and not self.net:
            raise ConfigError("routes: --routes needs --net")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ConfigError(f"seeds: expected distinct non-negative integers, got {self.seeds}")
        if self.dt_s <= 0 or self.dt_s != int(self.dt_s):
            raise ConfigError(f"dt_s: expected a positive whole number of seconds, got {self.dt_s}")
        if self.duration_s < self.dt_s:
            raise ConfigError(f"duration_s: expected >= dt_s ({self.dt_s}), got {self.duration_s}")
        if self.duration_s % self.dt_s:
            raise ConfigError(f"duration_s: expected a multiple of dt_s ({self.dt_s}), got {self.duration_s}")
        if self.warmup_s < 0 or self.warmup_s != int(self.warmup_s):
            raise ConfigError(f"warmup_s: expected a whole number >= 0, got {self.warmup_s}")
        if self.max_slots < 1:
            raise ConfigError(f"max_slots: expected >= 1, got {self.max_slots}")
        if self.margin_m < 0:
            raise ConfigError(f"margin_m: expected >= 0, got {self.margin_m}")
        if self.insertion_period_s is not None and self.insertion_period_s <= 0:
            raise ConfigError(f"insertion_period_s: expected > 0, got {self.insertion_period_s}")
        if self.hotspots not in ("default", "none"):
            raise ConfigError(f"hotspots: expected 'default' or 'none', got '{self.hotspots}'")
        if self.grid_size < 2:
            raise ConfigError(f"grid_size: expected >= 2, got {self.grid_size}")
        if self.anti_gridlock not in ANTI_GRIDLOCK_CHOICES:
            raise ConfigError(
                f"anti_gridlock: expected one of {', '.join(ANTI_GRIDLOCK_CHOICES)}, got '{self.anti_gridlock}'"
            )
        if self.target_vehicles is not None and not 0 < self.target_vehicles <= self.max_slots:
            raise ConfigError(
                f"vehicles: expected a target mean number of vehicles in (0, max_slots = "
                f"{self.max_slots}], got {self.target_vehicles:g} (the bank stores at most "
                "max_slots vehicles per frame; raise --max-slots)"
            )

    @property
    def num_frames(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @property
    def period_s(self) -> float:
        if self.insertion_period_s is not None:
            return float(self.insertion_period_s)
        return SCENARIO_PERIODS.get(self.scenario or "", 1.0)

    @property
    def plan(self) -> demand.HotspotPlan:
        return demand.DEFAULT_PLAN if self.hotspots == "default" else demand.UNIFORM_PLAN

    @property
    def gridlock_measures(self) -> bool:
        """Whether the gridlock measures apply (``anti_gridlock``, ``auto`` resolved)."""
        if self.anti_gridlock == "auto":
            return self.scenario is None
        return self.anti_gridlock == "on"


def _prepare_network(cfg: BuildConfig, workdir: Path) -> tuple[Path, dict[str, Any]]:
    """Create / crop / import the network; returns its path and provenance metadata."""
    info: dict[str, Any] = {}
    if cfg.scenario == "grid10":
        out = workdir / "grid.net.xml"
        info["netgenerate"] = network.generate_grid(out, cfg.grid_size, cfg.grid_spacing_m, cfg.grid_speed_mps)
    elif cfg.scenario == "berlin":
        src = network.berlin_source()
        full = network.read_net(src)
        window = network.busiest_window(full, cfg.window_m)
        out = workdir / "berlin.net.xml"
        info["source"] = "<SUMO_HOME>/tools/game/DRT/osm.net.xml"
        info["source_sha256"] = sha256_file(src)
        info["crop_window_net_coords_m"] = list(window)
        info["crop_rule"] = (
            f"{cfg.window_m:g} m square with the most passenger lane length (50 m search grid); "
            "edges entirely inside; largest connected component"
        )
        info["netconvert"] = network.crop_net(full, out, window)
    elif cfg.osm:
        src = Path(cfg.osm).resolve()
        out = workdir / "osm.net.xml"
        info["source"] = src.name
        info["source_sha256"] = sha256_file(src) if src.is_file() else None
        info["netconvert"] = network.import_osm(src, out)
    else:
        src = Path(cfg.net or "").resolve()
        if not src.is_file():
            raise TraceError(f"network file {cfg.net} does not exist")
        info["source"] = src.name
        info["source_sha256"] = sha256_file(src)
        out = plain_or_gzip(src, workdir)  # SUMO reads gzip itself; bzip2 is decompressed
    info["net_sha256"] = sha256_net_body(out)
    return out, info


@dataclass(frozen=True)
class PreparedNetwork:
    """A network ready to simulate: its SUMO file, provenance metadata and parsed form
    (blocks below ``min_block_length_m`` dropped); see :func:`prepare_network`."""

    path: Path
    meta: dict[str, Any]
    net: network.NetInfo


def prepare_network(cfg: BuildConfig, workdir: Path) -> PreparedNetwork:
    """Create / crop / import / check the network of ``cfg`` in ``workdir`` (done once per build;
    the calibration reuses it for its pilot runs)."""
    net_file, net_meta = _prepare_network(cfg, Path(workdir).resolve())
    net = _drop_small_blocks(network.read_net(net_file), cfg.min_block_length_m)
    return PreparedNetwork(net_file, net_meta, net)


def _drop_small_blocks(net: network.NetInfo, min_len: float) -> network.NetInfo:
    keep = np.flatnonzero(net.block_lane_length >= min_len)
    if keep.size == 0:
        raise TraceError(f"network {net.path} has no junction with >= {min_len:g} m of incident lanes")
    new = {int(k): i for i, k in enumerate(keep)}
    lane_blocks = {lane: tuple(new[k] for k in ks if k in new) for lane, ks in net.lane_blocks.items()}
    return replace(
        net,
        block_ids=[net.block_ids[k] for k in keep],
        block_xy=net.block_xy[keep],
        block_lane_length=net.block_lane_length[keep],
        lane_blocks=lane_blocks,
    )


def build(
    cfg: BuildConfig,
    progress: bool = True,
    workdir: Path | None = None,
    prepared: PreparedNetwork | None = None,
) -> TraceBank:
    """Build the trace bank described by ``cfg`` (``S = len(cfg.seeds)`` SUMO runs).

    ``workdir`` keeps the intermediate files (network, weights, trips) when given;
    otherwise a temporary directory is used and removed. ``prepared``: the network of
    ``cfg`` already made by :func:`prepare_network` (it is made here otherwise). The
    bank's ``meta.health`` holds :func:`jaxmec.traces.health.assess` with the default
    thresholds.
    """
    cfg.validate()
    tmp = None
    if workdir is None:
        tmp = tempfile.mkdtemp(prefix="jaxmec-traces-")
        work = Path(tmp)
    else:
        work = Path(workdir).resolve()
        work.mkdir(parents=True, exist_ok=True)
    try:
        bank = _build(cfg, work, progress, prepared or prepare_network(cfg, work))
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    meta = bank.meta
    meta["health"] = health.assess(bank)
    return dataclasses.replace(bank, meta_json=json.dumps(meta, sort_keys=True))


def _build(cfg: BuildConfig, work: Path, progress: bool, prepared: PreparedNetwork) -> TraceBank:
    net = prepared.net
    x0, y0, x1, y1 = net.bbox
    origin = np.array([x0 - cfg.margin_m, y0 - cfg.margin_m])
    area = np.array([x1 - x0 + 2 * cfg.margin_m, y1 - y0 + 2 * cfg.margin_m])
    measures = gridlock.measures(cfg.gridlock_measures, net, cfg.max_slots)
    per_seed, demand_stats = _simulate_seeds(cfg, work, progress, net, origin, area, measures)
    meta = _bank_meta(cfg, prepared, origin, measures, per_seed, demand_stats)
    stack = lambda name: np.stack([getattr(a, name) for a in per_seed])
    return TraceBank(
        positions=stack("positions"),
        present=stack("present"),
        speeds=stack("speeds"),
        vehicle_ids=stack("vehicle_ids"),
        block_density=stack("block_density"),
        block_centres=(net.block_xy - origin).astype(np.float32),
        block_lane_length=net.block_lane_length.astype(np.float32),
        overflow=np.asarray([a.overflow for a in per_seed], np.int32),
        area=area.astype(np.float32),
        bs_position=(area / 2).astype(np.float32),
        road_segments=(net.segments - origin).astype(np.float32),
        dt_s=float(cfg.dt_s),
        meta_json=json.dumps(meta, sort_keys=True),
    )


def _plan(cfg: BuildConfig) -> demand.HotspotPlan:
    """The demand's hotspot plan: the config's, or uniform when the routes are given."""
    return cfg.plan if not cfg.routes else demand.UNIFORM_PLAN


def _simulate_seeds(
    cfg: BuildConfig,
    work: Path,
    progress: bool,
    net: Any,
    origin: np.ndarray,
    area: np.ndarray,
    measures: Any,
) -> tuple[list[SeedArrays], list[Any]]:
    """One SUMO run per seed (its random trips first, unless the routes are given): the per-seed arrays and
    the trips' statistics."""
    per_seed: list[SeedArrays] = []
    demand_stats = []
    for seed in cfg.seeds:
        if cfg.routes:
            route_file = Path(cfg.routes).resolve()
            if not route_file.is_file():
                raise TraceError(f"routes file {cfg.routes} does not exist")
        else:
            route_file = work / f"trips_s{seed}.rou.xml"
            plan, extra = _plan(cfg), measures.randomtrips
            trips = demand.generate_trips(
                net, work, route_file, plan, seed, cfg.period_s, cfg.warmup_s, cfg.duration_s, extra
            )
            demand_stats.append(trips)
        arrays = simulate_seed(
            net,
            route_file,
            seed,
            origin,
            area,
            cfg.num_frames,
            cfg.dt_s,
            cfg.warmup_s,
            cfg.max_slots,
            progress=progress,
            sumo_extra=measures.sumo,
        )
        per_seed.append(arrays)
    return per_seed, demand_stats


def _insertion_meta(cfg: BuildConfig, demand_stats: list[Any], measures: Any) -> dict[str, Any]:
    """How the vehicles were inserted: the routes file, or randomTrips' period, seeds, statistics and calibration."""
    if cfg.routes:
        return {"routes_file": Path(cfg.routes).name, "routes_sha256": sha256_file(Path(cfg.routes))}
    return {
        "tool": "randomTrips.py",
        "period_s": cfg.period_s,
        "seed_rule": "randomTrips --seed 1000*seed + period; sumo --seed seed",
        "trip_attributes": demand.TRIP_ATTRIBUTES,
        "per_seed": demand_stats,
        **({"randomtrips_options": list(measures.randomtrips)} if measures.randomtrips else {}),
        **(
            {"target_vehicles": cfg.target_vehicles, "calibration": [list(pn) for pn in cfg.calibration]}
            if cfg.target_vehicles is not None
            else {}
        ),
    }


def _bank_meta(
    cfg: BuildConfig,
    prepared: PreparedNetwork,
    origin: np.ndarray,
    measures: Any,
    per_seed: list[SeedArrays],
    demand_stats: list[Any],
) -> dict[str, Any]:
    """The bank's ``meta_json``: versions, network, recording, insertion, gridlock measures and the command."""
    T = cfg.num_frames
    net = prepared.net
    sumo_args = sumo_command(Path("NET"), Path("ROUTES"), 0, cfg.warmup_s + (T - 1) * cfg.dt_s + 1, measures.sumo)
    plan = _plan(cfg)
    return {
        "schema_version": SCHEMA_VERSION,
        "scenario": cfg.scenario or ("osm" if cfg.osm else "net"),
        "sumo_version": sumo_version(),
        "jaxmec_version": jaxmec.__version__,
        "network": prepared.meta,
        "seeds": list(cfg.seeds),
        "dt_s": float(cfg.dt_s),
        "warmup_s": float(cfg.warmup_s),
        "duration_s": float(cfg.duration_s),
        "simulated_s": float(cfg.warmup_s + (T - 1) * cfg.dt_s),
        "max_slots": int(cfg.max_slots),
        "margin_m": float(cfg.margin_m),
        "area_origin_net_coords_m": [round(float(v), 4) for v in origin],
        "min_block_length_m": float(cfg.min_block_length_m),
        "block_junction_ids": net.block_ids,
        "insertion": _insertion_meta(cfg, demand_stats, measures),
        "anti_gridlock": {
            "setting": cfg.anti_gridlock,
            "enabled": cfg.gridlock_measures,
            "sumo_options": list(measures.sumo),
            "randomtrips_options": list(measures.randomtrips),
        },
        "hotspots": demand.resolved_plan(net, plan, origin, demand.period_bounds(plan, cfg.warmup_s, cfg.duration_s)),
        "sumo_options": sumo_args[1:],
        "teleports_per_seed": [a.teleports for a in per_seed],
        "config": {k: v for k, v in asdict(cfg).items() if k not in ("command", "calibration")},
        "command": list(cfg.command),
    }


def config_from_meta(meta: dict[str, Any], seeds: tuple[int, ...] | None = None) -> BuildConfig:
    """The :class:`BuildConfig` recorded in a bank's metadata (optionally other seeds)."""
    try:
        raw = dict(meta["config"])
    except (KeyError, TypeError) as exc:
        raise TraceError("trace metadata has no 'config' entry to rebuild from") from exc
    raw = {**LEGACY_CONFIG, **raw}
    raw["seeds"] = tuple(seeds if seeds is not None else raw["seeds"])
    raw["command"] = list(meta.get("command", []))
    try:
        return BuildConfig(**raw)
    except TypeError as exc:  # a field this jaxmec does not know
        raise TraceError(f"trace metadata 'config' does not fit this jaxmec: {exc}") from exc
