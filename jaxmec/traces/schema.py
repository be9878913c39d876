"""The trace-bank schema: what a stored SUMO trace holds, as arrays.

A trace bank is ``S`` independent SUMO runs (seeds) of one scenario, sampled
every ``dt`` seconds into ``T`` frames after the warm-up, with ``M`` vehicle
slots and ``K`` blocks (an intersection with its incident lanes, docs/model.md, System and geometry).
Coordinates are metres in *area coordinates*: the area is
``[0, area[0]] x [0, area[1]]`` (the network's bounding box plus a margin,
shifted so that its lower-left corner is the origin).

Slot policy: a vehicle entering the area takes the lowest free slot and keeps
it while it stays; the slot is freed when it leaves. A vehicle arriving while
all ``M`` slots are taken is not stored; every such vehicle-frame is counted
in ``overflow`` (per seed).

The arrays are a pytree (``flax.struct.dataclass``) ready for
``jax.device_put``; the metadata travels beside them as a static (non-pytree,
hashable) JSON string, ``meta_json``; ``TraceBank.meta`` parses it.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np
from flax import struct

#: Version of the on-disk layout. Bump when a field is added, removed or changes meaning.
SCHEMA_VERSION: int = 1

#: name -> (dtype, shape in symbols). ``S`` seeds, ``T`` frames, ``M`` slots, ``K`` blocks,
#: ``E`` road segments (for drawing only).
ARRAY_SCHEMA: dict[str, tuple[str, tuple[str | int, ...]]] = {
    "positions": ("float32", ("S", "T", "M", 2)),  # m, area coordinates; 0 where absent
    "present": ("bool", ("S", "T", "M")),  # slot holds a vehicle in this frame
    "speeds": ("float32", ("S", "T", "M")),  # m/s; 0 where absent
    "vehicle_ids": ("int32", ("S", "T", "M")),  # per-seed vehicle index; -1 where absent
    "block_density": ("float32", ("S", "T", "K")),  # veh/m on the block's lanes
    "block_centres": ("float32", ("K", 2)),  # m, junction positions
    "block_lane_length": ("float32", ("K",)),  # m, total incident lane length
    "overflow": ("int32", ("S",)),  # vehicle-frames dropped because all M slots were taken
    "area": ("float32", (2,)),  # m, (X_m, Y_m)
    "bs_position": ("float32", (2,)),  # m, default BS position (area centre)
    "road_segments": ("float32", ("E", 2, 2)),  # m, lane centre-line segments (drawing)
}


@struct.dataclass
class TraceBank:
    """Precomputed vehicle traffic of one scenario, ``S`` seeds x ``T`` frames.

    Shapes: ``positions [S, T, M, 2]`` (m), ``present [S, T, M]`` (bool),
    ``speeds [S, T, M]`` (m/s), ``vehicle_ids [S, T, M]`` (int32, -1 = empty),
    ``block_density [S, T, K]`` (veh/m), ``block_centres [K, 2]`` (m),
    ``block_lane_length [K]`` (m), ``overflow [S]`` (int32), ``area [2]`` (m),
    ``bs_position [2]`` (m), ``road_segments [E, 2, 2]`` (m).
    ``dt_s`` (frame spacing, s) and ``meta_json`` (a JSON object) are static.
    """

    positions: Any
    present: Any
    speeds: Any
    vehicle_ids: Any
    block_density: Any
    block_centres: Any
    block_lane_length: Any
    overflow: Any
    area: Any
    bs_position: Any
    road_segments: Any
    dt_s: float = struct.field(pytree_node=False, default=10.0)
    meta_json: str = struct.field(pytree_node=False, default="{}")

    @property
    def meta(self) -> dict[str, Any]:
        """The metadata (scenario, SUMO version, seeds, command...) as a dict."""
        return json.loads(self.meta_json)

    @property
    def num_seeds(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[1])

    @property
    def num_slots(self) -> int:
        return int(self.positions.shape[2])

    @property
    def num_blocks(self) -> int:
        return int(self.block_centres.shape[0])

    def arrays(self) -> dict[str, np.ndarray]:
        """The array fields as a ``name -> array`` dict (schema order)."""
        return {name: getattr(self, name) for name in ARRAY_SCHEMA}
