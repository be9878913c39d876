"""The per-agent observation (docs/model.md, MDP): local window, low-resolution global map, vector features.

:func:`observe` builds an :class:`~jaxmec.sim.types.Observation` from a slot's
:class:`~jaxmec.sim.types.SlotResult`: a fine ``R x R`` raster of the area (vehicle count,
vehicles with poor QoE, other UAVs, own UAV), from which each agent sees an ``L x L`` window
centred on itself (zero padded) and the raster average-pooled to ``G x G``; plus its own
normalised position, the slot fraction, the share of present vehicles it serves and a
shortage flag.

Partial observation (``EnvConfig.observe_others = False``, beyond the paper, docs/model.md): the other
UAVs appear in neither map, and an agent's global map shows only the pooled cells whose centre lies
within ``EnvParams.sensing_range_m`` of it. What an agent knows of the others then comes only through
the graph-attention messages: the setting in which the paper's claim that the GAT helps can be tested.

This is the area frame (``EnvConfig.frame = "area"``); the metric frame's egocentric observation, which
does not depend on the map's size, shape or place, is :mod:`jaxmec.sim.egocentric`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.sim import egocentric, lattice
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.params import EnvParams, coverage_radius_sq_m2, vehicle_slots
from jaxmec.sim.types import Observation, SlotResult

Array = jax.Array

#: Observation-raster binning tolerance, in cells (5 cm at grid10's 50 m cells): positions this close
#: below a cell boundary count in the upper cell, so that one-ulp rounding differences between
#: compiled programs (1 vs 2 devices) cannot move a vehicle sitting on a boundary.
RASTER_BIN_EPS: float = 1e-3


def raster_cells(cfg: EnvConfig, xy: Array, params: EnvParams) -> Array:
    """Raster cells ``[..., 2]`` of positions ``xy [..., 2]`` (m), robust to one-ulp rounding.

    Positions within :data:`RASTER_BIN_EPS` cells below a boundary count in the upper cell:
    grid10's vehicles drive on lattice-aligned roads, exactly on cell boundaries, and two
    compiled programs (e.g. 1 vs 2 devices) may round ``x / area * R`` one ulp apart.
    """
    r = cfg.raster_size
    return jnp.clip(jnp.floor(xy / params.trace.area * r + RASTER_BIN_EPS).astype(jnp.int32), 0, r - 1)


def raster_words(num_slots: int, num_uavs: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How the raster's three counts (vehicles, poor QoE, UAVs) are packed into int32 words.

    Returns ``(word [3], shift [3], mask [3])``: channel ``c``'s count is
    ``(words[..., word[c]] >> shift[c]) & mask[c]``. The counts of a cell are at most ``M``, ``M`` and ``N``,
    so with ``b = bit_length(M)`` they share one word (``vehicles + poor << b + uavs << 2b``) when
    ``2 b + bit_length(N) <= 31``; sums of packed words (pooling) then never carry between fields. Larger
    ``M`` gets one word per count.
    """
    b = max(num_slots, 1).bit_length()
    bu = max(num_uavs, 1).bit_length()
    if 2 * b + bu <= 31:
        return (
            np.zeros(3, np.int32),
            np.array([0, b, 2 * b], np.int32),
            np.array([(1 << b) - 1] * 2 + [(1 << bu) - 1], np.int32),
        )
    return np.arange(3, dtype=np.int32), np.zeros(3, np.int32), np.full(3, (1 << 31) - 1, np.int32)


def observe(
    cfg: EnvConfig, res: SlotResult, uav_cell: Array, t: Array, params: EnvParams, alive: Array | None = None
) -> Observation:
    """The observation of every agent (agents on the leading axis) after a slot.

    ``params``: for several maps, the slot's map view (:func:`~jaxmec.sim.params.map_view`); the
    vehicle counts are then scaled by that map's own ``M``. ``alive [N]`` bool (`EnvState.alive`;
    ``None``: all fly): absent UAVs appear in no map and get an all-False ``action_mask`` row.
    """
    if cfg.frame == "metric":
        return _observe_metric(cfg, res, uav_cell, t, params, alive)
    return _observe_area(cfg, res, uav_cell, t, params, alive)


def _observe_area(
    cfg: EnvConfig, res: SlotResult, uav_cell: Array, t: Array, params: EnvParams, alive: Array | None
) -> Observation:
    """:func:`observe` in the area frame (the module docstring)."""
    r, w, g = cfg.raster_size, cfg.window_size, cfg.global_size
    n = cfg.num_uavs
    m_slots = res.present.shape[0]
    # The raster holds integer counts packed into int32 words (:func:`raster_words`), built by ONE scatter-add
    # of the M vehicles and the N UAVs into [R*R, W] (one-hot counting is ~50x slower on XLA:CPU; a float
    # [R*R, 3] scatter costs ~3x more); the G x G pooling sums packed words. The counts are unpacked and scaled
    # where each map is written: one elementwise pass per output, no channel concatenation (a concatenate
    # along the minor axis is a per-element branch on XLA:CPU).
    word, shift, mask = raster_words(m_slots, n)
    nw = int(word.max()) + 1
    k = r // g
    veh, uav = _packed_counts(res, params, shift, nw, n, alive)
    vc = raster_cells(cfg, res.vehicle_xy, params)  # [M, 2]
    uc = raster_cells(cfg, res.uav_xyz[:, :2], params)  # [N, 2]
    cells = jnp.concatenate([vc[:, 0] * r + vc[:, 1], uc[:, 0] * r + uc[:, 1]])
    raster = jnp.zeros((r * r, nw), jnp.int32).at[cells].add(jnp.concatenate([veh, uav], 0))  # [R*R, W]
    pooled = raster.reshape(g, k, g, k, nw).sum((1, 3)).reshape(g * g, nw)  # [G*G, W]

    others = 1.0 if cfg.observe_others else 0.0
    unpack = _area_unpacker((word, shift, mask), nw, (r * r) / vehicle_slots(params, m_slots), others)

    # Local window: one gather from the zero-padded packed raster, unpacked in the pass that writes it.
    p = w // 2
    padded = jnp.pad(raster.reshape(r, r, nw), ((p, p), (p, p), (0, 0)))
    win = jax.vmap(lambda c: jax.lax.dynamic_slice(padded, (c[0], c[1], 0), (w, w, nw)))(uc)  # [N, w, w, W]
    own_adjust = np.zeros((w, w, 4), np.float32)
    own_adjust[p, p, 2], own_adjust[p, p, 3] = -others, 1.0
    local = unpack(win) + own_adjust

    # Global map: the pooled raster (average: / k^2); the own UAV is a one-hot of its pooled cell.
    ug = uc // k
    own_g = (ug[:, 0:1] * g + ug[:, 1:2] == jnp.arange(g * g)[None, :]).astype(jnp.float32) * (1.0 / (k * k))
    pooled4 = unpack(pooled) * (1.0 / (k * k))  # [G*G, 4]
    global_map = (pooled4[None] + own_g[..., None] * np.array([0.0, 0.0, -others, 1.0], np.float32)).reshape(n, g, g, 4)
    if not cfg.observe_others:
        global_map = within_sensing_range(global_map, res.uav_xyz, params)

    vector = vector_features(cfg, res, t, params)
    obs = Observation(
        local=local,
        global_map=global_map,
        vector=vector,
        action_mask=lattice.action_mask(cfg, uav_cell, params),
        uav_positions_m=res.uav_xyz,
    )
    return obs if alive is None else without_absent(obs, alive)


def _area_unpacker(
    packing: tuple[np.ndarray, np.ndarray, np.ndarray], nw: int, scale: Any, others: float
) -> Callable[[Array], Array]:
    """The area frame's ``unpack``: packed words ``[..., W]`` int32 -> the four channels ``[..., 4]`` float32.

    Per output channel (vehicles, poor QoE, other UAVs, own UAV): the word, shift, mask and scale of its count
    (``packing`` = :func:`raster_words`; vehicle counts times ``scale``, other UAVs times ``others``). The
    own-UAV channel reads nothing (mask 0); the own UAV (always at the window centre) moves from the "other
    UAVs" count to the "own UAV" channel by a constant adjustment where the maps are written.
    """
    word, shift, mask = packing
    ch_word = np.append(word, 0)
    ch_shift = np.append(shift, 0).astype(np.int32)
    ch_mask = np.append(mask, 0).astype(np.int32)
    ch_scale = jnp.stack([jnp.asarray(scale, jnp.float32)] * 2 + [jnp.float32(others), jnp.float32(0.0)])

    def unpack(words: Array) -> Array:
        sel = words[..., ch_word] if nw > 1 else words
        return (jnp.right_shift(sel, ch_shift) & ch_mask).astype(jnp.float32) * ch_scale

    return unpack


def _observe_metric(
    cfg: EnvConfig, res: SlotResult, uav_cell: Array, t: Array, params: EnvParams, alive: Array | None
) -> Observation:
    """:func:`observe` in the metric frame: the packed counts and vector features of this module, the maps of
    :func:`jaxmec.sim.egocentric.observe`."""
    word, shift, mask = raster_words(res.present.shape[0], cfg.num_uavs)
    veh, uav = _packed_counts(res, params, shift, int(word.max()) + 1, cfg.num_uavs, alive)
    vector = vector_features(cfg, res, t, params)
    obs = egocentric.observe(cfg, res, uav_cell, t, params, (veh, uav, word, shift, mask), vector)
    return obs if alive is None else without_absent(obs, alive)


def _packed_counts(
    res: SlotResult, params: EnvParams, shift: np.ndarray, nw: int, n: int, alive: Array | None
) -> tuple[Array, Array]:
    """The raster's per-vehicle ``[M, W]`` and per-UAV ``[N, W]`` packed count words (:func:`raster_words`):
    present, poor QoE (present and MOS below ``poor_mos``), one UAV (0 for an absent one)."""
    present_i = res.present.astype(jnp.int32)
    poor_i = present_i * (res.mos < params.poor_mos).astype(jnp.int32)
    if nw == 1:
        veh = (present_i + jnp.left_shift(poor_i, int(shift[1])))[:, None]  # [M, 1]
        uav = jnp.full((n, 1), 1 << int(shift[2]), jnp.int32)
    else:
        veh = jnp.stack([present_i, poor_i, jnp.zeros_like(present_i)], -1)  # [M, 3]
        uav = jnp.broadcast_to(jnp.array([0, 0, 1], jnp.int32), (n, 3))
    if alive is not None:  # an absent UAV adds nothing to the raster
        uav = uav * alive.astype(jnp.int32)[:, None]
    return veh, uav


def within_sensing_range(global_map: Array, uav_xyz: Array, params: EnvParams) -> Array:
    """Partial observation: ``global_map [N, G, G, 4]`` with the map channels of the pooled cells whose centre
    lies beyond ``params.sensing_range_m`` (horizontal, m) of each UAV zeroed; the own-UAV channel is kept."""
    g = global_map.shape[1]
    pc = (jnp.arange(g, dtype=jnp.float32) + 0.5) / g
    cx = pc[:, None] * params.trace.area[0]  # [G, 1] pooled-cell centres (m), x index first
    cy = pc[None, :] * params.trace.area[1]  # [1, G]
    d2 = (cx[None] - uav_xyz[:, None, None, 0]) ** 2 + (cy[None] - uav_xyz[:, None, None, 1]) ** 2
    seen = (d2 <= params.sensing_range_m**2).astype(jnp.float32)[..., None]  # [N, G, G, 1]
    return global_map * (seen * np.array([1.0, 1.0, 1.0, 0.0], np.float32) + np.array([0.0, 0.0, 0.0, 1.0], np.float32))


def vector_features(cfg: EnvConfig, res: SlotResult, t: Array, params: EnvParams) -> Array:
    """``[N, 6]`` the vector features (``VECTOR_FEATURES``): own ``(x / X, y / Y, h / h_max)``, ``t / T``, the
    share of the present vehicles the UAV serves, and 1 if a short block's centre lies within its coverage.
    The metric frame gives the BS's offset from the UAV (:func:`~jaxmec.sim.egocentric.bs_offset`) instead of
    ``(x / X, y / Y)``."""
    served = res.load[1:]  # [N]
    n_present = jnp.maximum(res.present.astype(jnp.float32).sum(), 1.0)
    blocks = params.trace.block_centres  # [K, 2]
    # Explicit components: a reduction over a size-2 axis is very slow on XLA:CPU.
    dk2 = (blocks[None, :, 0] - res.uav_xyz[:, None, 0]) ** 2 + (blocks[None, :, 1] - res.uav_xyz[:, None, 1]) ** 2
    shortage = ((dk2 <= coverage_radius_sq_m2(params)) & res.short[None, :]).any(-1)
    if cfg.frame == "metric":
        px, py = egocentric.bs_offset(res, params)
    else:
        px, py = res.uav_xyz[:, 0] / params.trace.area[0], res.uav_xyz[:, 1] / params.trace.area[1]
    return jnp.stack(
        [
            px,
            py,
            res.uav_xyz[:, 2] / params.altitudes_m[-1],
            jnp.broadcast_to(t.astype(jnp.float32) / cfg.episode_slots, (cfg.num_uavs,)),
            served / n_present,
            shortage.astype(jnp.float32),
        ],
        axis=-1,
    )


def without_absent(obs: Observation, alive: Array) -> Observation:
    """``obs`` with the absent UAVs' rows (``alive [N]`` False, `EnvState.alive`) zeroed and their
    ``action_mask`` rows all False, the mark by which policies, the GAT and the losses leave them out."""
    on = alive.astype(jnp.float32)
    return dataclasses.replace(
        obs,
        local=obs.local * on[:, None, None, None],
        global_map=obs.global_map * on[:, None, None, None],
        vector=obs.vector * on[:, None],
        action_mask=obs.action_mask & alive[:, None],
    )
