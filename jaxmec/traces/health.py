"""Traffic health of a trace bank: is it gridlocked, overfull or off its vehicle target?

Everything is computed from a bank's arrays (``vehicle_ids``, ``speeds``, ``present``,
``overflow``, ``block_density``, ``dt_s``), so it works for banks built before this
module existed as well as for new ones (whose metadata also stores the report, ``meta.health``).

* **stuck share**: the share of the vehicles stored in the bank (distinct ``vehicle_ids``
  per seed, over all seeds) that stand still — speed below ``stuck_speed_mps`` (default
  0.1 m/s, SUMO's own "waiting" speed) — in consecutive frames of their slot spanning at
  least ``stuck_time_s`` (default 300 s, SUMO's default ``--time-to-teleport``). A run of
  ``k`` such frames spans ``(k - 1) * dt_s`` seconds (a lower bound of the real stop).
  Waiting at a red light lasts up to ~2 min (the shipped banks' longest stop is 120 s);
  standing 5 min means a jam that does not clear.
* **overflow**: vehicle-frames beyond the ``M`` slots (not stored), and their share of all
  vehicle-frames in the area.
* **full frames**: the share of frames in which all ``M`` slots are taken. With the gridlock
  measures SUMO inserts no more than ``M`` vehicles (``--max-num-vehicles``), so nothing
  overflows, but a full frame means departures are being held back: the demand exceeds what
  the bank can store.
* **vehicles in the area**: ``(present.sum() + overflow.sum()) / (S * T)`` per frame — the
  quantity ``--vehicles`` calibrates — and the stored mean ``present.sum() / (S * T)``.
* **short-block share**: the share of frames with at least one block above the shortage
  density ``lam`` (0.02 veh/m, docs/model.md, System and geometry).

:func:`problems` turns a report into warnings against the limits below (a gridlocked or
overfull bank is not a usable trace); ``jaxmec traces build --strict`` refuses such a bank.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.traces.schema import TraceBank

#: A vehicle slower than this (m/s) stands still (SUMO counts waiting time below 0.1 m/s).
STUCK_SPEED_MPS: float = 0.1
#: Standing still at least this long (s) is being stuck (SUMO's default time-to-teleport).
STUCK_TIME_S: float = 300.0
#: Default shortage threshold lambda (veh/m), docs/model.md, System and geometry.
DEFAULT_LAMBDA: float = 0.02
#: Warn above this share of stuck vehicles.
MAX_STUCK_SHARE: float = 0.10
#: Warn above this many overflow vehicle-frames (any overflow: vehicles that the bank lost).
MAX_OVERFLOW: int = 0
#: Warn above this share of frames with all M slots taken.
MAX_FULL_FRAME_SHARE: float = 0.05
#: Warn when the vehicles in the area miss a ``--vehicles`` target by more than this fraction.
VEHICLES_TOLERANCE: float = 0.15


def check_thresholds(stuck_speed_mps: float, stuck_time_s: float) -> None:
    """Raise ConfigError naming the flag when a stuck threshold is not a positive number."""
    if not (np.isfinite(stuck_speed_mps) and stuck_speed_mps > 0):
        raise ConfigError(f"--stuck-speed: expected a speed > 0 m/s, got {stuck_speed_mps}")
    if not (np.isfinite(stuck_time_s) and stuck_time_s > 0):
        raise ConfigError(f"--stuck-time: expected a duration > 0 s, got {stuck_time_s}")


def longest_stops(
    vehicle_ids: np.ndarray,
    speeds: np.ndarray,
    present: np.ndarray,
    dt_s: float,
    stuck_speed_mps: float = STUCK_SPEED_MPS,
) -> tuple[np.ndarray, np.ndarray]:
    """Longest standstill (s) of every vehicle of one seed.

    Inputs are one seed's ``[T, M]`` arrays. Returns ``(ids [V], seconds [V])``: the distinct
    stored vehicle ids and, for each, the longest ``(k - 1) * dt_s`` over runs of ``k``
    consecutive frames in which it holds the same slot at a speed below ``stuck_speed_mps``
    (``-dt_s`` for a vehicle never seen standing).
    """
    ids = np.asarray(vehicle_ids)
    still = np.asarray(present) & (np.asarray(speeds) < stuck_speed_mps)
    T, M = ids.shape
    run = np.zeros(M, np.int64)
    prev = np.full(M, -1, ids.dtype)
    n_ids = int(ids.max()) + 1 if ids.size and ids.max() >= 0 else 0
    best = np.zeros(n_ids, np.int64)
    for t in range(T):
        run = np.where(still[t], np.where(ids[t] == prev, run + 1, 1), 0)
        hit = still[t]
        if hit.any():
            np.maximum.at(best, ids[t][hit], run[hit])
        prev = ids[t]
    seen = np.unique(ids[np.asarray(present)])
    return seen, (best[seen] - 1).astype(np.float64) * float(dt_s)


def assess(
    bank: TraceBank,
    stuck_speed_mps: float = STUCK_SPEED_MPS,
    stuck_time_s: float = STUCK_TIME_S,
    lam: float = DEFAULT_LAMBDA,
) -> dict[str, Any]:
    """The health report of ``bank`` (a JSON-able dict; see the module docstring)."""
    check_thresholds(stuck_speed_mps, stuck_time_s)
    present = np.asarray(bank.present)
    S, T = bank.num_seeds, bank.num_frames
    stuck = vehicles = 0
    longest = 0.0
    for s in range(S):
        _, secs = longest_stops(bank.vehicle_ids[s], bank.speeds[s], present[s], bank.dt_s, stuck_speed_mps)
        vehicles += secs.size
        stuck += int((secs >= stuck_time_s).sum())
        longest = max(longest, float(secs.max()) if secs.size else 0.0)
    overflow = int(np.asarray(bank.overflow, np.int64).sum())
    stored = int(present.sum())
    short = (np.asarray(bank.block_density) > lam).any(axis=2)  # [S, T]
    teleports = bank.meta.get("teleports_per_seed")
    return {
        "stuck_speed_mps": float(stuck_speed_mps),
        "stuck_time_s": float(stuck_time_s),
        "vehicles": int(vehicles),
        "stuck_vehicles": int(stuck),
        "stuck_share": float(stuck / vehicles) if vehicles else 0.0,
        "longest_stop_s": longest,
        "overflow": overflow,
        "overflow_share": float(overflow / (stored + overflow)) if stored + overflow else 0.0,
        "full_frame_share": float((present.sum(axis=2) >= bank.num_slots).mean()),
        "present_mean": float(stored / (S * T)),
        "in_area_mean": float((stored + overflow) / (S * T)),
        "lambda": float(lam),
        "short_frame_share": float(short.mean()),
        "teleports": int(sum(teleports)) if isinstance(teleports, list) else None,
    }


def problems(
    report: dict[str, Any],
    target_vehicles: float | None = None,
    gridlock_measures: bool = True,
) -> list[str]:
    """What is wrong with a bank of this ``report`` (empty when healthy), one message each,
    with what to try (``gridlock_measures``: whether the bank was built with them).

    Limits: stuck share above :data:`MAX_STUCK_SHARE`, overflow above :data:`MAX_OVERFLOW`,
    full-frame share above :data:`MAX_FULL_FRAME_SHARE` (with the measures, whose vehicle cap
    turns overflow into held-back departures), vehicles in the area off
    ``target_vehicles`` by more than :data:`VEHICLES_TOLERANCE`.
    """
    out = []
    if report["stuck_share"] > MAX_STUCK_SHARE:
        out.append(
            f"{100 * report['stuck_share']:.1f}% of the vehicles ({report['stuck_vehicles']} of "
            f"{report['vehicles']}) stood still (< {report['stuck_speed_mps']:g} m/s) for >= "
            f"{report['stuck_time_s']:g} s, limit {100 * MAX_STUCK_SHARE:g}%: the traffic is "
            "gridlocked; try a lower --vehicles (or a larger --period)"
            + (", --anti-gridlock on" if not gridlock_measures else "")
            + " or a network with traffic lights"
        )
    if report["overflow"] > MAX_OVERFLOW:
        out.append(
            f"{report['overflow']} vehicle-frames overflowed the slots "
            f"({100 * report['overflow_share']:.1f}% of the vehicles in the area were not stored; "
            f"{report['in_area_mean']:.1f} vehicles in the area on average), limit "
            f"{MAX_OVERFLOW}: try a larger --max-slots or a lower --vehicles"
        )
    if gridlock_measures and report["full_frame_share"] > MAX_FULL_FRAME_SHARE:
        # with the measures SUMO caps the vehicles at M (without them a full frame overflows)
        out.append(
            f"{100 * report['full_frame_share']:.1f}% of the frames hold all slots (limit "
            f"{100 * MAX_FULL_FRAME_SHARE:g}%): the demand exceeds what the bank stores and SUMO "
            "holds departures back; try a lower --vehicles (or a larger --period) or a larger "
            "--max-slots"
        )
    if target_vehicles:
        off = report["in_area_mean"] / target_vehicles - 1.0
        if abs(off) > VEHICLES_TOLERANCE:
            out.append(
                f"{report['in_area_mean']:.1f} vehicles in the area on average, {100 * off:+.0f}% "
                f"off the target --vehicles {target_vehicles:g} (tolerance "
                f"{100 * VEHICLES_TOLERANCE:g}%): the seeds differ from the calibration seed; try "
                "more seeds or a longer --duration"
            )
    return out


def format_health(report: dict[str, Any]) -> list[str]:
    """The health lines of ``jaxmec traces info`` / ``traces build``."""
    tele = report.get("teleports")
    return [
        f"  health: vehicles in the area (stored + overflow) per frame: mean "
        f"{report['in_area_mean']:.1f}   stored: mean {report['present_mean']:.1f}   overflow "
        f"{report['overflow']} vehicle-frames ({100 * report['overflow_share']:.1f}%)   frames "
        f"with all slots taken: {100 * report['full_frame_share']:.1f}%",
        f"  health: stuck (< {report['stuck_speed_mps']:g} m/s for >= "
        f"{report['stuck_time_s']:g} s): {report['stuck_vehicles']} of {report['vehicles']} "
        f"vehicles ({100 * report['stuck_share']:.1f}%), longest stop {report['longest_stop_s']:g} s"
        f";   frames with a short block (D_k > {report['lambda']:g} veh/m): "
        f"{100 * report['short_frame_share']:.1f}%" + (f";   SUMO teleports: {tele}" if tele is not None else ""),
    ]
