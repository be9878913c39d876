"""The metric frame's observation (``EnvConfig.frame = "metric"``; docs/model.md, Observation frames).

Nothing an agent sees depends on the map's size, shape or place:

* the raster has cells of ``cell_m / raster_per_cell`` metres over the lattice (:func:`raster_shape`, the
  largest map's cells; each map's own cells centred on it, :func:`~jaxmec.sim.lattice.geometry`);
* the local window is the ``L x L`` raster cells around the UAV, as in the area frame;
* the global map is egocentric: ``G x G`` cells of ``global_pool x global_pool`` raster cells centred on
  the UAV (average-pooled), instead of the whole area pooled to ``G x G``;
* channel 3 is ``on_map`` (the share of the cell inside the map; 0 in the padding beyond its edges) instead of
  the own UAV, which sits at the centre of both maps by construction;
* the maps hold plain counts: the local window the vehicles (and UAVs) per raster cell, the global map those
  per global-map cell divided by ``global_pool`` (so that both read a few units where traffic is dense); the
  area frame instead scales by the map's area over its ``M``, which would make the same street read
  differently on a larger map;
* the vector features give the BS as the offset from the UAV in units of :data:`VECTOR_SCALE_M` instead of
  the UAV's position as fractions of the map's sides.

Partial observation (``observe_others = False``) works as in the area frame: no other-UAV channel, and the
global map only within ``EnvParams.sensing_range_m`` of the UAV (cells by their centre's distance).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.sim import lattice
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.params import EnvParams
from jaxmec.sim.types import Observation, SlotResult

Array = jax.Array

#: The length (m) that scales the BS offset of the metric frame's vector features.
VECTOR_SCALE_M: float = 1000.0
#: Channel names of the metric frame's maps (the area frame's are ``types.OBS_CHANNELS``).
METRIC_CHANNELS: tuple[str, ...] = ("vehicles", "poor_qoe", "other_uavs", "on_map")
#: Vector features of the metric frame (the area frame's are ``types.VECTOR_FEATURES``).
METRIC_VECTOR_FEATURES: tuple[str, ...] = ("bs_dx", "bs_dy", "h", "slot_fraction", "served_share", "shortage")
#: Binning tolerance in raster cells, as ``observation.RASTER_BIN_EPS``.
BIN_EPS: float = 1e-3


def raster_shape(cfg: EnvConfig) -> tuple[int, int]:
    """``(R_x, R_y)``: the metric raster's cells, ``raster_per_cell`` per lattice cell."""
    s = cfg.raster_per_cell
    return s * cfg.lattice_xy[0], s * cfg.lattice_xy[1]


def raster_cell_m(cfg: EnvConfig) -> float:
    """The side of a metric raster cell (m)."""
    return cfg.cell_m / cfg.raster_per_cell


def raster_cells(cfg: EnvConfig, xy: Array, params: EnvParams) -> Array:
    """Metric raster cells ``[..., 2]`` int32 of positions ``xy [..., 2]`` (m), clipped to the raster."""
    origin = lattice.geometry(cfg, params).origin_m
    cell = jnp.floor((xy - origin) / raster_cell_m(cfg) + BIN_EPS).astype(jnp.int32)
    return jnp.clip(cell, 0, jnp.asarray(raster_shape(cfg), jnp.int32) - 1)


def uav_raster_cells(cfg: EnvConfig, uav_cell: Array) -> Array:
    """``[N, 2]`` int32: the raster cell whose lower corner (or centre, for odd ``raster_per_cell``) holds each
    UAV, from its lattice cell (exact integers)."""
    s = cfg.raster_per_cell
    return uav_cell[:, :2] * s + s // 2


def on_map_raster(cfg: EnvConfig, params: EnvParams) -> Array:
    """``[R_x, R_y]`` float32: 1 for the raster cells whose centre lies inside the map ``[0, X] x [0, Y]``."""
    rx, ry = raster_shape(cfg)
    origin = lattice.geometry(cfg, params).origin_m
    area = params.trace.area
    c = raster_cell_m(cfg)
    cx = origin[0] + (jnp.arange(rx, dtype=jnp.float32) + 0.5) * c
    cy = origin[1] + (jnp.arange(ry, dtype=jnp.float32) + 0.5) * c
    inside_x = (cx >= 0) & (cx <= area[0])
    inside_y = (cy >= 0) & (cy <= area[1])
    return (inside_x[:, None] & inside_y[None, :]).astype(jnp.float32)


def global_offsets_m(cfg: EnvConfig) -> np.ndarray:
    """``[G]`` float32: the centres of the global map's cells relative to the UAV along one axis (m)."""
    g, k = cfg.global_size, cfg.global_pool
    return ((np.arange(g) + 0.5) * k - (g * k) // 2).astype(np.float32) * np.float32(raster_cell_m(cfg))


def observe(
    cfg: EnvConfig,
    res: SlotResult,
    uav_cell: Array,
    t: Array,
    params: EnvParams,
    packed: tuple[Array, Array, np.ndarray, np.ndarray, np.ndarray],
    vector: Array,
) -> Observation:
    """The metric frame's observation of every agent after a slot (module docstring).

    ``packed``: ``(vehicle words [M, W], UAV words [N, W], word [3], shift [3], mask [3])`` of
    :func:`~jaxmec.sim.observation.raster_words` (absent UAVs already counted as nothing); ``vector [N, 6]``:
    the vector features (:func:`vector_features`).
    """
    veh, uav, word, shift, mask = packed
    rx, ry = raster_shape(cfg)
    nw = veh.shape[-1]
    vc = raster_cells(cfg, res.vehicle_xy, params)  # [M, 2]
    uc = uav_raster_cells(cfg, uav_cell)  # [N, 2]
    cells = jnp.concatenate([vc[:, 0] * ry + vc[:, 1], uc[:, 0] * ry + uc[:, 1]])
    raster = jnp.zeros((rx * ry, nw), jnp.int32).at[cells].add(jnp.concatenate([veh, uav], 0)).reshape(rx, ry, nw)
    onmap = on_map_raster(cfg, params)
    w, g, k = cfg.window_size, cfg.global_size, cfg.global_pool
    half = (g * k) // 2
    p = max(w // 2, half)
    padded = jnp.pad(raster, ((p, p), (p, p), (0, 0)))
    padded_on = jnp.pad(onmap, ((p, p), (p, p)))

    others = 1.0 if cfg.observe_others else 0.0
    ch_scale = np.array([1.0, 1.0, others], np.float32)
    ch_word, ch_shift, ch_mask = word, shift.astype(np.int32), mask.astype(np.int32)

    def unpack(words: Array) -> Array:  # [..., W] int32 -> [..., 3] float32 counts
        sel = words[..., ch_word] if nw > 1 else words
        return (jnp.right_shift(sel, ch_shift) & ch_mask).astype(jnp.float32) * ch_scale

    def window(c: Array, size: int, lo: int) -> tuple[Array, Array]:
        start = c - lo + p
        words = jax.lax.dynamic_slice(padded, (start[0], start[1], 0), (size, size, nw))
        return words, jax.lax.dynamic_slice(padded_on, (start[0], start[1]), (size, size))

    own = np.zeros((1, 1, 4), np.float32)
    own[0, 0, 2] = -others
    win, win_on = jax.vmap(lambda c: window(c, w, w // 2))(uc)  # [N, w, w, W], [N, w, w]
    local = jnp.concatenate([unpack(win), win_on[..., None]], -1)
    local = local.at[:, w // 2, w // 2].add(own[0, 0])

    big, big_on = jax.vmap(lambda c: window(c, g * k, half))(uc)  # [N, gk, gk, W], [N, gk, gk]
    pooled = big.reshape(-1, g, k, g, k, nw).sum((2, 4))
    pooled_on = big_on.reshape(-1, g, k, g, k).mean((2, 4))
    inv = 1.0 / k
    global_map = jnp.concatenate([unpack(pooled) * inv, pooled_on[..., None]], -1)
    global_map = global_map.at[:, g // 2, g // 2].add(own[0, 0] * inv)
    if not cfg.observe_others:
        global_map = global_map * sensing_mask(cfg, params)
    return Observation(
        local=local,
        global_map=global_map,
        vector=vector,
        action_mask=lattice.action_mask(cfg, uav_cell, params),
        uav_positions_m=res.uav_xyz,
    )


def sensing_mask(cfg: EnvConfig, params: EnvParams) -> Array:
    """``[G, G, 4]`` float32: 1 on the channels of the global-map cells whose centre lies within
    ``params.sensing_range_m`` of the UAV, and on the ``on_map`` channel everywhere."""
    off = global_offsets_m(cfg)
    d2 = off[:, None] ** 2 + off[None, :] ** 2
    seen = (d2 <= params.sensing_range_m**2).astype(jnp.float32)[..., None]
    return seen * np.array([1.0, 1.0, 1.0, 0.0], np.float32) + np.array([0.0, 0.0, 0.0, 1.0], np.float32)


def bs_offset(res: SlotResult, params: EnvParams) -> tuple[Array, Array]:
    """``([N], [N])``: the BS's offset from each UAV along x and y, in units of :data:`VECTOR_SCALE_M`."""
    bs = params.bs_position_m
    return (bs[0] - res.uav_xyz[:, 0]) / VECTOR_SCALE_M, (bs[1] - res.uav_xyz[:, 1]) / VECTOR_SCALE_M
