"""Run SUMO (libsumo) once per seed and sample frames into slot arrays.

Slot policy (schema.py): at every frame, a vehicle that already holds a slot keeps
it; slots of vehicles that left are freed; then vehicles without a slot take the
lowest free slots, those waiting from earlier frames (overflowed before) first,
then new ones in libsumo's (deterministic) ID order. A vehicle that finds no free
slot is not stored in that frame and adds one to ``overflow``; it tries again at
the next frame. ``vehicle_ids`` numbers vehicles per seed in order of first
appearance in a frame (0, 1, 2, ...), whether or not they got a slot.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass
from pathlib import Path

import libsumo
import numpy as np
from tqdm import tqdm

from jaxmec.errors import SumoError
from jaxmec.traces.network import NetInfo
from jaxmec.traces.sumo_tools import sumo_binary


@dataclass
class SeedArrays:
    """One seed's frames: ``positions [T, M, 2]`` (m, area coords), ``present [T, M]``,
    ``speeds [T, M]`` (m/s), ``vehicle_ids [T, M]`` (-1 empty), ``block_density [T, K]``
    (veh/m), ``overflow`` (vehicle-frames), ``running [T]`` (all vehicles in the
    network, stored or not) and ``teleports`` (SUMO jam teleports, whole run)."""

    positions: np.ndarray
    present: np.ndarray
    speeds: np.ndarray
    vehicle_ids: np.ndarray
    block_density: np.ndarray
    overflow: int
    running: np.ndarray
    teleports: int


class SlotAllocator:
    """Streaming slot assignment of the slot policy above (``M`` slots)."""

    def __init__(self, num_slots: int) -> None:
        self.num_slots = num_slots
        self.slot_of: dict[str, int] = {}
        self.free: list[int] = list(range(num_slots))
        self.waiting: dict[str, None] = {}  # ordered set, earliest first
        self.index_of: dict[str, int] = {}
        self.overflow = 0

    def update(self, ids: list[str]) -> tuple[dict[str, int], list[str]]:
        """Apply one frame's vehicle list; returns ``(vehicle -> slot, overflowed ids)``."""
        current = dict.fromkeys(ids)
        for vid in [v for v in self.slot_of if v not in current]:
            heapq.heappush(self.free, self.slot_of.pop(vid))
        self.waiting = {v: None for v in self.waiting if v in current}
        for vid in ids:
            if vid not in self.index_of:
                self.index_of[vid] = len(self.index_of)
            if vid not in self.slot_of and vid not in self.waiting:
                self.waiting[vid] = None
        dropped = []
        for vid in list(self.waiting):
            if self.free:
                self.slot_of[vid] = heapq.heappop(self.free)
                del self.waiting[vid]
            else:
                dropped.append(vid)
        self.overflow += len(dropped)
        return self.slot_of, dropped


def sumo_command(net_file: Path, route_file: Path, seed: int, end_s: float, extra: tuple[str, ...] = ()) -> list[str]:
    """The SUMO command line used for one seed (1 s steps, fixed ``--seed``).

    ``extra`` options (``--option value`` pairs, the gridlock measures of
    :mod:`jaxmec.traces.gridlock`) replace the value of an option already in the list and are
    appended otherwise (SUMO refuses an option given twice).
    """
    cmd = [
        str(sumo_binary("sumo")),
        "--net-file",
        str(net_file),
        "--route-files",
        str(route_file),
        "--begin",
        "0",
        "--end",
        f"{end_s:g}",
        "--step-length",
        "1",
        "--seed",
        str(seed),
        "--time-to-teleport",
        "300",
        "--ignore-route-errors",
        "true",
        "--no-step-log",
        "true",
        "--no-warnings",
        "true",
        "--duration-log.disable",
        "true",
        "--xml-validation",
        "never",
    ]
    for opt, value in zip(extra[::2], extra[1::2], strict=True):
        if opt in cmd:
            cmd[cmd.index(opt) + 1] = value
        else:
            cmd += [opt, value]
    return cmd


class _FrameRecorder:
    """Writes each frame's vehicles (read through libsumo) into one seed's arrays (``T`` frames, ``M`` slots,
    ``K`` blocks), positions shifted by ``origin`` (m) into area coordinates."""

    def __init__(self, net: NetInfo, num_frames: int, num_slots: int, origin: np.ndarray) -> None:
        T, M, K = num_frames, num_slots, len(net.block_ids)
        self.positions = np.zeros((T, M, 2), np.float32)
        self.present = np.zeros((T, M), bool)
        self.speeds = np.zeros((T, M), np.float32)
        self.vehicle_ids = np.full((T, M), -1, np.int32)
        self.counts = np.zeros((T, K), np.float64)
        self.running = np.zeros(T, np.int32)
        self.alloc = SlotAllocator(M)
        self.net, self.origin = net, origin

    def record(self, t: int) -> None:
        """Frame ``t``: every vehicle SUMO has now counts in its lane's blocks and, with a slot, is stored."""
        ids = list(libsumo.vehicle.getIDList())
        self.running[t] = len(ids)
        slots, _ = self.alloc.update(ids)
        vget = libsumo.vehicle
        for vid in ids:
            for k in self.net.lane_blocks.get(vget.getLaneID(vid), ()):
                self.counts[t, k] += 1.0
            m = slots.get(vid)
            if m is None:
                continue
            x, y = vget.getPosition(vid)
            self.positions[t, m] = (x - self.origin[0], y - self.origin[1])
            self.speeds[t, m] = vget.getSpeed(vid)
            self.present[t, m] = True
            self.vehicle_ids[t, m] = self.alloc.index_of[vid]

    def arrays(self, area: np.ndarray, teleports: int) -> SeedArrays:
        """The seed's arrays: positions clipped to ``[0, area]`` (0 where empty), block densities in veh/m."""
        np.clip(self.positions, 0.0, area.astype(np.float32), out=self.positions)
        self.positions[~self.present] = 0.0
        density = (self.counts / self.net.block_lane_length[None, :]).astype(np.float32)
        return SeedArrays(
            self.positions,
            self.present,
            self.speeds,
            self.vehicle_ids,
            density,
            self.alloc.overflow,
            self.running,
            teleports,
        )


def simulate_seed(
    net: NetInfo,
    route_file: Path,
    seed: int,
    origin: np.ndarray,
    area: np.ndarray,
    num_frames: int,
    dt_s: float,
    warmup_s: float,
    num_slots: int,
    progress: bool = True,
    sumo_extra: tuple[str, ...] = (),
) -> SeedArrays:
    """Simulate one seed with libsumo and return its :class:`SeedArrays`.

    Frame ``t`` is the state at simulation time ``warmup_s + t * dt_s`` (s); positions
    are shifted by ``origin`` (m) into area coordinates and clipped to ``[0, area]``.
    ``sumo_extra``: options appended to the SUMO command (:func:`sumo_command`).
    """
    frames = _FrameRecorder(net, num_frames, num_slots, origin)
    end_s = warmup_s + (num_frames - 1) * dt_s
    cmd = sumo_command(net.path, route_file, seed, end_s + 1, sumo_extra)
    teleports = 0
    try:
        libsumo.start(cmd)
    except Exception as exc:  # libsumo raises TraCIException / FatalTraCIError
        raise SumoError(f"libsumo could not start SUMO: {exc}\n  command: {' '.join(cmd)}") from exc
    try:
        bar = tqdm(total=int(end_s), desc=f"SUMO seed {seed}", unit="s", disable=not progress, leave=False)
        now = 0.0
        for t in range(num_frames):
            target = warmup_s + t * dt_s
            while now < target:
                libsumo.simulationStep()
                teleports += libsumo.simulation.getStartingTeleportNumber()
                now = libsumo.simulation.getTime()
                bar.update(1)
            frames.record(t)
        bar.close()
    except SumoError:
        raise
    except Exception as exc:
        raise SumoError(f"SUMO failed during the run of seed {seed}: {exc}\n  command: {' '.join(cmd)}") from exc
    finally:
        libsumo.close()
    return frames.arrays(area, teleports)
