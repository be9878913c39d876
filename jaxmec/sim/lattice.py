"""The UAVs' 3-D lattice (docs/model.md, System and geometry): cell positions, legal moves, flat state indices.

A UAV sits at lattice cell ``(ix, iy, ih)``: the centre of horizontal cell ``(ix, iy)`` of a
``G_x x G_y`` grid, at altitude level ``ih`` (height ``EnvParams.altitudes_m[ih]``). Where the grid lies
is :func:`geometry`: with ``EnvConfig.frame = "area"`` it spreads evenly over the map's area; with
``"metric"`` its cells are ``EnvConfig.cell_m`` metres, the map's own ``extent`` of them centred on it, and
the cells beyond the extent (the padding up to the largest map of a multi-map env) are off the map: no
move enters them. Pure functions of the static :class:`~jaxmec.sim.config.EnvConfig` and arrays.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.params import EnvParams

Array = jax.Array


class Geometry(NamedTuple):
    """Where the horizontal lattice lies on a map (:func:`geometry`).

    Attributes:
      origin_m: ``[2]`` float32, the corner of cell ``(0, 0)`` (m; negative when metric cells overhang the map).
      cell_m: ``[2]`` float32, the cell sides (m).
      extent: ``[2]`` int32, the map's own cells per axis (``lattice_xy`` in the area frame).
    """

    origin_m: Array
    cell_m: Array
    extent: Array


def map_extent(area_m: Array, cell_m: float, lattice_xy: tuple[int, int]) -> Array:
    """``[2]`` int32, a map's own metric cells per axis: its side over ``cell_m`` rounded to the nearest whole
    number (halves up), at least 1, at most ``lattice_xy``. Rounding keeps the lattice within half a cell of
    the map's edges (a UAV's coverage reaches beyond them)."""
    cells = jnp.floor(jnp.asarray(area_m, jnp.float32) / cell_m + 0.5).astype(jnp.int32)
    return jnp.clip(cells, 1, jnp.asarray(lattice_xy, jnp.int32))


def metric_lattice_xy(areas_m: Sequence[Sequence[float]], cell_m: float) -> tuple[int, int]:
    """The metric lattice of maps with sides ``areas_m`` (m): per axis the cells of the largest map
    (:func:`map_extent`)."""
    cells = [[max(1, math.floor(float(np.float32(a) / np.float32(cell_m)) + 0.5)) for a in side] for side in areas_m]
    return (max(c[0] for c in cells), max(c[1] for c in cells))


def geometry(cfg: EnvConfig, params: EnvParams) -> Geometry:
    """The lattice's :class:`Geometry` on ``params``'s map (several maps: pass the seed's
    :func:`~jaxmec.sim.params.map_view`).

    ``area``: ``origin 0``, ``cell = area / lattice_xy``, ``extent = lattice_xy``. ``metric``: ``cell = cell_m``,
    ``extent`` = :func:`map_extent`, and the extent centred on the map: ``origin = (area - extent cell_m) / 2``.
    """
    area = jnp.asarray(params.trace.area, jnp.float32)
    if cfg.frame == "area":
        full = jnp.asarray(cfg.lattice_xy, jnp.int32)
        return Geometry(jnp.zeros(2, jnp.float32), area / jnp.asarray(cfg.lattice_xy, jnp.float32), full)
    extent = map_extent(area, cfg.cell_m, cfg.lattice_xy)
    side = jnp.full(2, cfg.cell_m, jnp.float32)
    return Geometry((area - extent.astype(jnp.float32) * side) / 2, side, extent)


def cell_positions_m(cfg: EnvConfig, cell: Array, params: EnvParams) -> Array:
    """Lattice indices ``[..., 3]`` -> positions ``[..., 3]`` (m): cell centres, level heights."""
    h = params.altitudes_m[cell[..., 2]]
    if cfg.frame == "area":
        gx, gy = cfg.lattice_xy
        area = params.trace.area
        x = (cell[..., 0].astype(jnp.float32) + 0.5) * (area[0] / gx)
        y = (cell[..., 1].astype(jnp.float32) + 0.5) * (area[1] / gy)
        return jnp.stack([x, y, h], axis=-1)
    geo = geometry(cfg, params)
    x = geo.origin_m[0] + (cell[..., 0].astype(jnp.float32) + 0.5) * geo.cell_m[0]
    y = geo.origin_m[1] + (cell[..., 1].astype(jnp.float32) + 0.5) * geo.cell_m[1]
    return jnp.stack([x, y, h], axis=-1)


def lattice_max(cfg: EnvConfig, params: EnvParams | None = None) -> Array:
    """``[3]`` int32, the largest index on each lattice axis (``metric``: of ``params``'s map, which it needs)."""
    gx, gy = cfg.lattice_xy
    if cfg.frame == "area":
        return jnp.array([gx - 1, gy - 1, cfg.num_altitudes - 1], jnp.int32)
    if params is None:
        raise ConfigError("frame='metric': the lattice's extent depends on the map; pass the env params")
    extent = geometry(cfg, params).extent
    return jnp.concatenate([extent - 1, jnp.array([cfg.num_altitudes - 1], jnp.int32)])


def on_map(cfg: EnvConfig, cell_xy: Array, params: EnvParams) -> Array:
    """``[...]`` bool: the horizontal cells ``cell_xy [..., 2]`` that lie on ``params``'s map (always in ``area``)."""
    if cfg.frame == "area":
        return jnp.ones(cell_xy.shape[:-1], bool)
    extent = geometry(cfg, params).extent
    return (cell_xy[..., 0] < extent[0]) & (cell_xy[..., 1] < extent[1])


def column_of(cfg: EnvConfig, positions_m: Array, params: EnvParams) -> Array:
    """``[..., 2]`` int32, the horizontal cell of the map's own lattice under each position ``[..., 2]`` (m)."""
    if cfg.frame == "area":
        gx, gy = cfg.lattice_xy
        area = params.trace.area
        return jnp.stack(
            [
                jnp.clip(jnp.floor(positions_m[..., 0] / area[0] * gx), 0, gx - 1),
                jnp.clip(jnp.floor(positions_m[..., 1] / area[1] * gy), 0, gy - 1),
            ],
            -1,
        ).astype(jnp.int32)
    geo = geometry(cfg, params)
    cell = jnp.floor((positions_m - geo.origin_m) / geo.cell_m).astype(jnp.int32)
    return jnp.clip(cell, 0, geo.extent - 1)


def action_deltas(cfg: EnvConfig) -> Array:
    """``[A, 3]`` int32 lattice steps of the configured action set (row 0 = stay)."""
    return jnp.asarray(ACTION_SETS[cfg.action_set])


def action_mask(cfg: EnvConfig, uav_cell: Array, params: EnvParams | None = None) -> Array:
    """``[..., N, A]`` bool: True where the move keeps the UAV on the lattice (``metric``: on ``params``'s map)."""
    nxt = uav_cell[..., :, None, :] + action_deltas(cfg)
    return ((nxt >= 0) & (nxt <= lattice_max(cfg, params))).all(-1)


def move(cfg: EnvConfig, uav_cell: Array, actions: Array, params: EnvParams | None = None) -> Array:
    """Apply one lattice step per UAV (``actions [..., N]``); moves off the lattice (``metric``: off ``params``'s
    map) are clipped."""
    delta = action_deltas(cfg)[jnp.asarray(actions, jnp.int32)]
    return jnp.clip(uav_cell + delta, 0, lattice_max(cfg, params))


def initial_level(cfg: EnvConfig, params: EnvParams) -> Array:
    """int32 altitude level nearest ``cfg.initial_altitude_m``."""
    return jnp.argmin(jnp.abs(params.altitudes_m - cfg.initial_altitude_m)).astype(jnp.int32)


def num_states(cfg: EnvConfig) -> int:
    """``S = G_x * G_y * G_h``: the lattice points, the tabular state space of one UAV."""
    gx, gy, gh = cfg.lattice
    return gx * gy * gh


def cell_to_state(cell: Array, lattice: tuple[int, int, int]) -> Array:
    """Lattice cells ``[..., 3]`` -> flat state index ``[...]`` int32, ``(ix * G_y + iy) * G_h + ih``."""
    _, gy, gh = lattice
    cell = jnp.asarray(cell, jnp.int32)
    return (cell[..., 0] * gy + cell[..., 1]) * gh + cell[..., 2]


def state_to_cell(s: Array, lattice: tuple[int, int, int]) -> Array:
    """Inverse of :func:`cell_to_state`: ``[...]`` -> ``[..., 3]`` int32."""
    _, gy, gh = lattice
    s = jnp.asarray(s, jnp.int32)
    return jnp.stack([s // (gy * gh), (s // gh) % gy, s % gh], axis=-1)


def all_cells(lattice: tuple[int, int, int]) -> np.ndarray:
    """``[G_x * G_y * G_h, 3]`` int32, every lattice point, in state-index order."""
    gx, gy, gh = lattice
    g = np.stack(np.meshgrid(np.arange(gx), np.arange(gy), np.arange(gh), indexing="ij"), -1)
    return g.reshape(-1, 3).astype(np.int32)


def horizontal_cells(lattice_xy: tuple[int, int]) -> np.ndarray:
    """``[G_x * G_y, 2]`` int32, every horizontal cell ``(ix, iy)``, ``ix`` major."""
    gx, gy = lattice_xy
    return np.stack(np.meshgrid(np.arange(gx), np.arange(gy), indexing="ij"), -1).reshape(-1, 2).astype(np.int32)


def cells_from_positions(positions_m: Array, area: Array, altitudes: Array, lattice: tuple[int, int, int]) -> Array:
    """Decode lattice cells ``[..., 3]`` from UAV positions ``[..., 3]`` (m), e.g. ``obs.uav_positions_m``.

    Positions are lattice-cell centres and exact altitude levels, so this inverts
    :func:`cell_positions_m` (nearest level for the height).
    """
    gx, gy, gh = lattice
    ix = jnp.clip(jnp.floor(positions_m[..., 0] / area[0] * gx), 0, gx - 1).astype(jnp.int32)
    iy = jnp.clip(jnp.floor(positions_m[..., 1] / area[1] * gy), 0, gy - 1).astype(jnp.int32)
    dh = jnp.abs(positions_m[..., 2:3] - altitudes)  # [..., G_h]
    # Nearest level without argmax: the first level attaining the minimum distance.
    lvl = jnp.where(dh == dh.min(-1, keepdims=True), jnp.arange(gh), gh).min(-1).astype(jnp.int32)
    return jnp.stack([ix, iy, lvl], axis=-1)


def first_max_index(x: Array, valid: Array) -> Array:
    """Index of the first maximum of ``x`` over the last axis among ``valid`` entries (max + equality).

    ``argmax`` is slow on XLA:CPU (it does not vectorise); ties go to the lowest index.
    """
    xm = jnp.where(valid, x, -jnp.inf)
    best = xm.max(-1, keepdims=True)
    idx = jax.lax.broadcasted_iota(jnp.int32, x.shape, x.ndim - 1)
    return jnp.where(valid & (xm == best), idx, x.shape[-1]).min(-1).astype(jnp.int32)
