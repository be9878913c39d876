"""Several trace banks as one (``--scenario grid10,berlin``): train one policy across maps.

:func:`combine_banks` turns ``P`` banks into a :class:`MapSet`: one combined :class:`TraceBank`
whose trace seeds are the maps' seeds concatenated map-major (map 0's seeds first), plus the
per-map geometry with a leading map axis ``P``. The banks are made to share their shapes:

* vehicle slots padded to the largest ``M`` (padded slots: ``present`` False, positions and
  speeds 0, ``vehicle_ids`` -1);
* blocks padded to the largest ``K`` (``block_density`` 0, centres 0, lane length 0, and
  ``block_mask`` False so that a padded block never counts as short);
* frames truncated to the shortest bank's ``T`` (recorded in the bank's metadata:
  ``frames_per_map``); equal frame spacings ``dt_s`` are required (a TraceError naming both maps).

The combined bank's own per-map fields (``area``, ``bs_position``, ``block_centres``,
``block_lane_length``, ``road_segments``) are map 0's; the simulator reads each seed's map
through :func:`jaxmec.sim.params.map_view`. :func:`split_maps` holds out the last seeds of *each*
map (:func:`jaxmec.traces.scenarios.split_trace` per map), so evaluation covers every map.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from typing import Any

import numpy as np

from jaxmec.errors import TraceError
from jaxmec.traces.io import default_trace_path
from jaxmec.traces.scenarios import SEED_AXIS_FIELDS, held_out_seeds, load_scenario, prepare_scenario, split_trace
from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank

#: Padding value of each seed-axis field (the slot / block axis beyond a map's own ``M`` / ``K``).
PAD_VALUES: dict[str, object] = {
    "positions": 0.0,
    "present": False,
    "speeds": 0.0,
    "vehicle_ids": -1,
    "block_density": 0.0,
}


@dataclasses.dataclass(frozen=True, eq=False)
class MapSet:
    """``P`` maps combined into one bank of ``S`` trace seeds (see the module docstring).

    Attributes:
      bank: the combined :class:`TraceBank` (``S = sum of the maps' seeds``, ``M``, ``K`` padded,
        ``T`` the shortest map's); its per-map fields are map 0's.
      names: ``P`` map names as the scenario gave them.
      banks: the ``P`` source banks (unpadded; after :func:`split_maps`, that split's seeds).
      seed_map: ``[S]`` int32, the map of each combined trace seed.
      seed_start, seed_count: ``[P]`` int32, each map's first combined seed and its number of seeds.
      area: ``[P, 2]`` float32 (m); bs_position: ``[P, 2]`` float32 (m, each map's default BS).
      block_centres: ``[P, K, 2]`` float32 (m); block_lane_length: ``[P, K]`` float32 (m, 0 where padded).
      block_mask: ``[P, K]`` bool, False for padded blocks.
      num_slots: ``[P]`` int32, each map's own vehicle slots ``M_p``.
    """

    bank: TraceBank
    names: tuple[str, ...]
    banks: tuple[TraceBank, ...]
    seed_map: np.ndarray
    seed_start: np.ndarray
    seed_count: np.ndarray
    area: np.ndarray
    bs_position: np.ndarray
    block_centres: np.ndarray
    block_lane_length: np.ndarray
    block_mask: np.ndarray
    num_slots: np.ndarray

    @property
    def num_maps(self) -> int:
        """``P``, the number of maps."""
        return len(self.names)

    def map_of_seed(self, seed: int) -> int:
        """The map index of combined trace seed ``seed``."""
        return int(self.seed_map[int(seed)])


def _pad(a: np.ndarray, axis: int, size: int, value: Any) -> np.ndarray:
    widths = [(0, 0)] * a.ndim
    widths[axis] = (0, size - a.shape[axis])
    return np.pad(a, widths, constant_values=value)


def _check_combinable(banks: tuple[TraceBank, ...], names: tuple[str, ...]) -> None:
    """TraceError unless there is one name per bank, at least one, and every bank has the first one's ``dt_s``."""
    if not banks or len(banks) != len(names):
        raise TraceError(f"combine_banks: expected one name per bank, got {len(banks)} bank(s), {len(names)} name(s)")
    for name, b in zip(names[1:], banks[1:], strict=True):
        if float(b.dt_s) != float(banks[0].dt_s):
            raise TraceError(
                f"scenario maps {names[0]!r} (dt_s = {banks[0].dt_s} s) and {name!r} (dt_s = {b.dt_s} s): "
                "their frame spacings differ; every map of a multi-map scenario needs the same dt_s"
            )


def _seed_axis_fields(banks: tuple[TraceBank, ...], t: int, m: int, k: int) -> dict[str, list[np.ndarray]]:
    """Each bank's per-seed arrays, truncated to ``t`` frames and padded to ``m`` vehicle slots and ``k`` blocks."""
    fields: dict[str, list[np.ndarray]] = {f: [] for f in SEED_AXIS_FIELDS}
    for b in banks:
        for f in SEED_AXIS_FIELDS:
            a = np.asarray(getattr(b, f)).astype(ARRAY_SCHEMA[f][0])
            if f != "overflow":
                a = a[:, :t]
                a = _pad(a, 2, k if f == "block_density" else m, PAD_VALUES[f])
            fields[f].append(a)
    return fields


def combine_banks(banks: Sequence[TraceBank], names: Sequence[str]) -> MapSet:
    """The :class:`MapSet` of ``banks`` (one per name in ``names``); see the module docstring.

    Raises TraceError for no banks, a name count that differs, or frame spacings that differ.
    """
    banks, names = tuple(banks), tuple(str(n) for n in names)
    _check_combinable(banks, names)
    t = min(b.num_frames for b in banks)
    k = max(b.num_blocks for b in banks)
    fields = _seed_axis_fields(banks, t, max(b.num_slots for b in banks), k)
    counts = np.array([b.num_seeds for b in banks], np.int32)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int32)
    centres = np.stack([_pad(np.asarray(b.block_centres, np.float32), 0, k, 0.0) for b in banks])
    lanes = np.stack([_pad(np.asarray(b.block_lane_length, np.float32), 0, k, 0.0) for b in banks])
    mask = np.stack([np.arange(k) < b.num_blocks for b in banks])
    area = np.stack([np.asarray(b.area, np.float32) for b in banks])
    bs = np.stack([np.asarray(b.bs_position, np.float32) for b in banks])
    meta = {
        "schema_version": SCHEMA_VERSION,
        "scenario": ",".join(names),
        "maps": list(names),
        "frames": t,
        "frames_per_map": [b.num_frames for b in banks],
        "slots_per_map": [b.num_slots for b in banks],
        "blocks_per_map": [b.num_blocks for b in banks],
        "seeds_per_map": counts.tolist(),
        "note": "combined by jaxmec.traces.multimap: M and K padded, frames truncated to the shortest map; "
        "area, bs_position, block_* and road_segments are map 0's (see MapSet)",
    }
    bank = TraceBank(
        **{f: np.concatenate(v, axis=0) for f, v in fields.items()},
        block_centres=centres[0],
        block_lane_length=lanes[0],
        area=area[0],
        bs_position=bs[0],
        road_segments=np.asarray(banks[0].road_segments, np.float32),
        dt_s=float(banks[0].dt_s),
        meta_json=json.dumps(meta, sort_keys=True),
    )
    return MapSet(
        bank=bank,
        names=names,
        banks=banks,
        seed_map=np.repeat(np.arange(len(banks), dtype=np.int32), counts),
        seed_start=starts,
        seed_count=counts,
        area=area,
        bs_position=bs,
        block_centres=centres,
        block_lane_length=lanes,
        block_mask=mask,
        num_slots=np.array([b.num_slots for b in banks], np.int32),
    )


def _identity(name: str) -> object:
    """What makes two map names the same map: the synthetic seed, or the resolved file."""
    if name == "synthetic" or name.startswith("synthetic:"):
        tail = name.split(":", 1)[1] if ":" in name else "0"
        return ("synthetic", int(tail) if tail.isdigit() else tail)
    return default_trace_path(name).resolve()


def load_maps(scenario: str) -> MapSet:
    """The :class:`MapSet` of a scenario naming one or more maps (``"grid10,berlin,synthetic:3"``).

    Raises ConfigError for an empty or repeated name, TraceError naming the map for a missing or
    malformed bank, two names of the same file, or frame spacings that differ.
    """
    names = prepare_scenario(scenario)
    seen: dict[object, str] = {}
    banks = []
    for name in names:
        try:
            ident = _identity(name)
            if ident in seen:
                raise TraceError(f"{name!r} and {seen[ident]!r} are the same map ({ident}); name each map once")
            seen[ident] = name
            banks.append(load_scenario(name))
        except TraceError as exc:
            raise TraceError(f"scenario {scenario!r}: {exc}") from exc
    return combine_banks(banks, names)


def split_maps(maps: MapSet, held_out: int) -> tuple[MapSet, MapSet]:
    """``(train, eval)``: the last ``held_out`` trace seeds of *each* map held out (``split_trace`` per map)."""
    parts = [split_trace(b, held_out) for b in maps.banks]
    return combine_banks([p[0] for p in parts], maps.names), combine_banks([p[1] for p in parts], maps.names)


def held_out_map_seeds(maps: MapSet, held_out: int) -> int:
    """Trace seeds :func:`split_maps` really holds out, summed over the maps."""
    return sum(held_out_seeds(b, held_out) for b in maps.banks)
