"""Initial UAV deployments (docs/model.md): ``margin``, ``random``, ``kmeans``, ``fixed`` / ``qlearning``.

* ``margin`` (the paper): farthest-point sampling over the lattice's boundary cells,
  starting farthest from the BS;
* ``random``: uniform horizontal cells;
* ``kmeans``: k-means (10 Lloyd iterations) of the start frame's vehicles, snapped to the lattice;
* ``fixed`` / ``qlearning``: the cells in ``EnvParams.deployment_cells`` (``qlearning``'s are
  filled by the Q-learning deployment search when the experiment builds the env).

All start at the altitude level nearest ``EnvConfig.initial_altitude_m``. With ``EnvConfig.frame =
"metric"`` every deployment keeps to the map's own cells (:func:`~jaxmec.sim.lattice.geometry`), and
``margin``'s boundary is that of the map's own cells.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.sim import lattice
from jaxmec.sim.config import CELL_DEPLOYMENTS, EnvConfig
from jaxmec.sim.params import EnvParams

Array = jax.Array


def initial_cells(cfg: EnvConfig, key: Array, seed: Array, frame: Array, params: EnvParams) -> Array:
    """``[N, 3]`` int32 initial lattice cells of the configured deployment."""
    gx, gy = cfg.lattice_xy
    n = cfg.num_uavs
    level = lattice.initial_level(cfg, params)
    if cfg.deployment in CELL_DEPLOYMENTS:
        return given_cells(cfg, params)
    if cfg.deployment == "random" and cfg.frame == "metric":
        extent = lattice.geometry(cfg, params).extent
        xy = jnp.floor(jax.random.uniform(key, (n, 2)) * extent).astype(jnp.int32)
    elif cfg.deployment == "random":
        idx = jax.random.randint(key, (n,), 0, gx * gy)
        xy = jnp.asarray(lattice.horizontal_cells(cfg.lattice_xy))[idx]
    elif cfg.deployment == "margin":
        xy = margin_cells_xy(cfg, params)
    else:  # kmeans
        xy = kmeans_cells_xy(cfg, key, seed, frame, params)
    return jnp.concatenate([xy, jnp.full((n, 1), level, jnp.int32)], axis=-1)


def margin_deployment(cfg: EnvConfig, params: EnvParams) -> Array:
    """``[N, 3]`` int32 the ``margin`` deployment (whatever ``cfg.deployment`` says)."""
    xy = margin_cells_xy(cfg, params)
    level = jnp.full((cfg.num_uavs, 1), lattice.initial_level(cfg, params), jnp.int32)
    return jnp.concatenate([xy, level], axis=-1)


def given_cells(cfg: EnvConfig, params: EnvParams) -> Array:
    """``params.deployment_cells`` (``[N, 3]``), clipped to the lattice; shape errors are static."""
    cells = params.deployment_cells
    shape = tuple(np.shape(cells)) if cells is not None else None
    if shape is None or shape[-2:] != (cfg.num_uavs, 3):
        hint = ""
        if cfg.deployment == "qlearning":
            hint = (
                " (deployment='qlearning' cells are filled in by the experiment; call "
                "jaxmec.agents.deployment_search.fill_deployment_cells)"
            )
        raise ConfigError(
            f"env_params.deployment_cells: deployment={cfg.deployment!r} needs [N, 3] = "
            f"[{cfg.num_uavs}, 3] lattice cells, got shape {list(shape) if shape else None}{hint}"
        )
    return jnp.clip(jnp.asarray(cells, jnp.int32), 0, lattice.lattice_max(cfg, params))


def margin_cells_xy(cfg: EnvConfig, params: EnvParams) -> Array:
    """``[N, 2]`` farthest-point sampling over boundary lattice points, starting farthest from the BS."""
    cand, valid = boundary_cells(cfg, params)
    cand3 = jnp.concatenate([cand, jnp.zeros((cand.shape[0], 1), jnp.int32)], -1)
    cand_xy = lattice.cell_positions_m(cfg, cand3, params)[:, :2]
    dist = lambda a, b: jnp.sqrt((a[..., 0] - b[..., 0]) ** 2 + (a[..., 1] - b[..., 1]) ** 2)  # noqa: E731
    d_bs = dist(cand_xy, params.bs_position_m)
    if valid is not None:  # metric: cells off the map's boundary never win
        d_bs = jnp.where(valid, d_bs, -jnp.inf)

    # Points are spread: each next point maximises its distance to the BS and to those chosen.
    # Ties (symmetric layouts) go to the lowest index, so the choice is deterministic.
    def pick(min_d: Array, _: None) -> tuple[Array, Array]:
        i = jnp.argmax(min_d)
        return jnp.minimum(min_d, dist(cand_xy, cand_xy[i])), i

    _, idx = jax.lax.scan(pick, d_bs, None, length=cfg.num_uavs)
    return cand[idx]


def boundary_cells(cfg: EnvConfig, params: EnvParams) -> tuple[Array, Array | None]:
    """The ``margin`` candidates: ``(cells [C, 2] int32, valid [C] bool or None)``. ``area``: the lattice's
    boundary cells (all valid); ``metric``: every lattice cell, valid on the boundary of the map's own cells."""
    gx, gy = cfg.lattice_xy
    grid = lattice.horizontal_cells(cfg.lattice_xy)
    if cfg.frame == "area":
        boundary = (grid[:, 0] == 0) | (grid[:, 0] == gx - 1) | (grid[:, 1] == 0) | (grid[:, 1] == gy - 1)
        return jnp.asarray(grid[boundary], jnp.int32), None
    last = lattice.geometry(cfg, params).extent - 1
    cells = jnp.asarray(grid, jnp.int32)
    edge = (cells[:, 0] == 0) | (cells[:, 0] == last[0]) | (cells[:, 1] == 0) | (cells[:, 1] == last[1])
    return cells, edge & lattice.on_map(cfg, cells, params)


def kmeans_cells_xy(cfg: EnvConfig, key: Array, seed: Array, frame: Array, params: EnvParams) -> Array:
    """``[N, 2]`` k-means (10 Lloyd iterations) of the start frame's vehicles, snapped to the lattice."""
    gx, gy = cfg.lattice_xy
    n = cfg.num_uavs
    pos = params.trace.positions[seed, frame]
    present = params.trace.present[seed, frame]
    # Initial centres: random present vehicles (uniform over the area if none present).
    logits = jnp.where(present, 0.0, -jnp.inf)
    logits = jnp.where(present.any(), logits, 0.0)
    k_init, k_fallback = jax.random.split(key)
    init_idx = jax.random.categorical(k_init, logits, shape=(n,))
    centres = pos[init_idx]
    fallback = jax.random.uniform(k_fallback, (n, 2)) * params.trace.area

    def lloyd(c: Array, _: None) -> tuple[Array, None]:
        d2 = (pos[None, :, 0] - c[:, None, 0]) ** 2 + (pos[None, :, 1] - c[:, None, 1]) ** 2  # [n, M]
        near = d2 == d2.min(0, keepdims=True)
        w = (near & present[None, :]).astype(jnp.float32)
        cnt = w.sum(-1, keepdims=True)
        return jnp.where(cnt > 0, (w @ pos) / jnp.maximum(cnt, 1.0), c), None

    centres, _ = jax.lax.scan(lloyd, centres, None, length=10)
    centres = jnp.where(present.any(), centres, fallback)
    if cfg.frame == "metric":
        return lattice.column_of(cfg, centres, params)
    cell = jnp.floor(centres / params.trace.area * jnp.array([gx, gy])).astype(jnp.int32)
    return jnp.clip(cell, 0, jnp.array([gx - 1, gy - 1]))
