"""The UAVs' 3-D lattice (docs/model.md, System and geometry): cell positions, legal moves, flat state indices.

A UAV sits at lattice cell ``(ix, iy, ih)``: the centre of horizontal cell ``(ix, iy)`` of a
``G_x x G_y`` grid over the area, at altitude level ``ih`` (height ``EnvParams.altitudes_m[ih]``).
Pure functions of the static :class:`~jaxmec.sim.config.EnvConfig` and arrays.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.sim.config import ACTION_SETS, EnvConfig
from jaxmec.sim.params import EnvParams

Array = jax.Array


def cell_positions_m(cfg: EnvConfig, cell: Array, params: EnvParams) -> Array:
    """Lattice indices ``[..., 3]`` -> positions ``[..., 3]`` (m): cell centres, level heights."""
    gx, gy = cfg.lattice_xy
    area = params.trace.area
    x = (cell[..., 0].astype(jnp.float32) + 0.5) * (area[0] / gx)
    y = (cell[..., 1].astype(jnp.float32) + 0.5) * (area[1] / gy)
    h = params.altitudes_m[cell[..., 2]]
    return jnp.stack([x, y, h], axis=-1)


def lattice_max(cfg: EnvConfig) -> Array:
    """``[3]`` int32, the largest index on each lattice axis."""
    gx, gy = cfg.lattice_xy
    return jnp.array([gx - 1, gy - 1, cfg.num_altitudes - 1], jnp.int32)


def action_deltas(cfg: EnvConfig) -> Array:
    """``[A, 3]`` int32 lattice steps of the configured action set (row 0 = stay)."""
    return jnp.asarray(ACTION_SETS[cfg.action_set])


def action_mask(cfg: EnvConfig, uav_cell: Array) -> Array:
    """``[..., N, A]`` bool: True where the move keeps the UAV on the lattice."""
    nxt = uav_cell[..., :, None, :] + action_deltas(cfg)
    return ((nxt >= 0) & (nxt <= lattice_max(cfg))).all(-1)


def move(cfg: EnvConfig, uav_cell: Array, actions: Array) -> Array:
    """Apply one lattice step per UAV (``actions [..., N]``); moves off the lattice are clipped."""
    delta = action_deltas(cfg)[jnp.asarray(actions, jnp.int32)]
    return jnp.clip(uav_cell + delta, 0, lattice_max(cfg))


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
