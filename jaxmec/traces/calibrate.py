"""Calibrate the insertion period so that a bank holds a target number of vehicles (``--vehicles``).

The quantity calibrated is the mean number of **vehicles in the area** per frame,
``(present.sum() + overflow.sum()) / T`` — stored plus overflowed vehicles, i.e. every
vehicle SUMO has driving (the area covers the whole network). Without overflow this is the
mean of ``present.sum(-1)``. Targets above ``M`` (``max_slots``) are refused: the bank could
not store them.

Each pilot is a full build of the first seed only (same duration, so the hotspot plan's
periods are the same). The number of vehicles ``n`` falls with the period ``p`` — by
Little's law ``n = mean trip time / p`` while traffic flows, faster once it congests — so the
search works on ``log n`` against ``log p``: the first step is Little's law from the initial
guess, later steps are secant steps through the last two pilots — through the closest pilots
on either side once the target is bracketed — with the slope clamped to :data:`SLOPE_RANGE`
and at most a factor 4 per step; a step that would leave the bracket goes to its geometric
midpoint instead. It stops when a pilot is within
``tolerance`` (default 5%) of the target and fails with a TraceError listing every period
tried after ``max_pilots`` (default 8) pilots.
"""

from __future__ import annotations

import math
import shutil
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces.build import BuildConfig, PreparedNetwork, build, prepare_network
from jaxmec.traces.network import NetInfo

#: Pilots must land within this fraction of the target (the seeds then spread around it).
TOLERANCE: float = 0.05
#: At most this many pilot runs.
MAX_PILOTS: int = 8
#: Default target for ``--net``/``--osm`` builds without ``--period``/``--vehicles``: this
#: fraction of the slots ``M`` (peaks stay below ``M``; the shipped banks peak ~25% above their mean).
DEFAULT_TARGET_FRACTION: float = 0.7
#: Range of the secant's slope d log n / d log p: -1 is Little's law in free flow, steeper means
#: congestion; shallower only happens through noise or the --max-num-vehicles cap, so it is clamped.
SLOPE_RANGE: tuple[float, float] = (-3.0, -0.7)
#: Mean speed (m/s) assumed for the initial Little's-law guess of the period.
GUESS_SPEED_MPS: float = 5.0
#: Route length / straight-line distance assumed for the initial guess.
GUESS_DETOUR: float = 1.3


def default_target(cfg: BuildConfig) -> float | None:
    """``DEFAULT_TARGET_FRACTION * max_slots`` for a ``--net``/``--osm`` build with random trips
    and no period given; None otherwise (built-in scenarios keep their tuned periods)."""
    if cfg.scenario or cfg.routes or cfg.insertion_period_s is not None:
        return None
    return round(DEFAULT_TARGET_FRACTION * cfg.max_slots, 1)


def initial_period(net: NetInfo, target: float) -> float:
    """Little's-law guess of the period (s): mean trip time / ``target``.

    The trip time is the mean straight-line distance between two length-weighted passenger
    edges (up to 1000 edges, evenly subsampled) times :data:`GUESS_DETOUR`, at
    :data:`GUESS_SPEED_MPS`.
    """
    idx = np.linspace(0, len(net.edge_ids) - 1, min(len(net.edge_ids), 1000)).astype(int)
    mid, w = net.edge_mid[idx], net.edge_length[idx]
    d = np.sqrt(((mid[:, None, :] - mid[None, :, :]) ** 2).sum(-1))
    mean_d = float((w[:, None] * w[None, :] * d).sum() / max(float(w.sum()) ** 2, 1e-9))
    trip_s = max(mean_d * GUESS_DETOUR / GUESS_SPEED_MPS, 10.0)
    return max(float(f"{trip_s / target:.4g}"), 0.001)


def pilot_vehicles(
    cfg: BuildConfig, period_s: float, prepared: PreparedNetwork, work: Path, progress: bool = False
) -> float:
    """Mean vehicles in the area per frame of a build of ``cfg``'s first seed at ``period_s``."""
    pilot_cfg = replace(cfg, seeds=cfg.seeds[:1], insertion_period_s=period_s, target_vehicles=None, calibration=())
    bank = build(pilot_cfg, progress=progress, workdir=work, prepared=prepared)
    return (float(bank.present.sum()) + float(bank.overflow.sum())) / bank.num_frames


def next_period(tried: list[tuple[float, float]], target: float) -> float:
    """The next period to try after the pilots ``tried`` = ``[(period_s, vehicles), ...]``."""
    ln = lambda n: math.log(max(n, 0.5))
    too_many = [pn for pn in tried if pn[1] > target]  # period too short
    too_few = [pn for pn in tried if pn[1] < target]
    lo = max(too_many) if too_many else None
    hi = min(too_few) if too_few else None
    bracketed = lo is not None and hi is not None and lo[0] < hi[0]
    # secant through the bracket's ends once there is one, else through the last two pilots
    if lo is not None and hi is not None and bracketed:
        (p0, n0), (p1, n1) = lo, hi
    else:
        (p0, n0), (p1, n1) = tried[-2] if len(tried) > 1 else tried[-1], tried[-1]
    if p0 == p1:
        slope = -1.0  # Little's law
    else:
        slope = (ln(n1) - ln(n0)) / (math.log(p1) - math.log(p0))
        slope = min(max(slope, SLOPE_RANGE[0]), SLOPE_RANGE[1])
    step = (ln(target) - ln(n1)) / slope
    step = min(max(step, -math.log(4.0)), math.log(4.0))
    p = p1 * math.exp(step)
    if lo is not None and hi is not None and bracketed and not lo[0] * 1.0001 < p < hi[0] / 1.0001:
        p = math.sqrt(lo[0] * hi[0])
    for digits in (4, 6):  # 4 significant digits, more if that lands on a tried period
        rounded = max(float(f"{p:.{digits}g}"), 0.001)
        if all(abs(rounded - pp) > 1e-9 for pp, _ in tried):
            return rounded
    return rounded


def calibrate_period(
    cfg: BuildConfig,
    target_vehicles: float,
    progress: bool = True,
    tolerance: float = TOLERANCE,
    max_pilots: int = MAX_PILOTS,
) -> BuildConfig:
    """``cfg`` with ``insertion_period_s`` calibrated for ``target_vehicles`` in the area.

    Also sets ``target_vehicles`` and ``calibration`` (the pilots). Starts from
    ``cfg.insertion_period_s`` when given, else from :func:`initial_period`. Raises
    ConfigError for a target outside ``(0, max_slots]`` or a ``--routes`` build, and
    TraceError when no pilot lands within ``tolerance``.
    """
    if not (math.isfinite(target_vehicles) and 0 < target_vehicles <= cfg.max_slots):
        raise ConfigError(
            f"--vehicles: expected a target in (0, --max-slots = {cfg.max_slots}], got "
            f"{target_vehicles:g} (the bank stores at most --max-slots vehicles per frame)"
        )
    if cfg.routes:
        raise ConfigError("--vehicles: cannot calibrate the insertion period of a --routes file")
    cfg = replace(cfg, target_vehicles=float(target_vehicles))
    cfg.validate()
    tmp = Path(tempfile.mkdtemp(prefix="jaxmec-calibrate-"))
    try:
        prepared = prepare_network(cfg, tmp)
        p = cfg.insertion_period_s or initial_period(prepared.net, target_vehicles)
        tried: list[tuple[float, float]] = []
        for _ in range(max_pilots):
            n = pilot_vehicles(cfg, p, prepared, tmp / "pilot", progress)
            tried.append((p, round(n, 2)))
            if progress:
                print(
                    f"calibrating --vehicles {target_vehicles:g}: period {p:g} s -> {n:.1f} vehicles in the area",
                    file=sys.stderr,
                    flush=True,
                )
            if abs(n / target_vehicles - 1.0) <= tolerance:
                return replace(cfg, insertion_period_s=p, calibration=tuple(tried))
            p = next_period(tried, target_vehicles)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    best = min(tried, key=lambda pn: abs(pn[1] - target_vehicles))
    raise TraceError(
        f"--vehicles {target_vehicles:g}: the calibration did not reach the target within "
        f"{100 * tolerance:g}% in {len(tried)} pilot runs of seed {cfg.seeds[0]}; closest: "
        f"{best[1]:.1f} vehicles at period {best[0]:g} s; tried (period s -> vehicles): "
        + ", ".join(f"{p:g} -> {n:.1f}" for p, n in tried)
        + ". The network may not carry that many vehicles without jamming: try a lower "
        "--vehicles, or give --period yourself"
    )
