"""Synthetic trace banks (no SUMO): for tests, scaling benchmarks and M >> 100.

Vehicles drive along the lines of a Manhattan grid (spacing ``block_m``) at
constant speed, wrapping around the area; a time-varying share of the slots is
present, and a few hotspots bias where vehicles are. Blocks are the grid's
junctions with their four half-streets. This is *not* SUMO traffic: it obeys
the trace-bank schema so that everything downstream can run without SUMO.
"""

from __future__ import annotations

import json

import numpy as np

from jaxmec.traces.schema import SCHEMA_VERSION, TraceBank


def _grid_positions(
    rng: np.random.Generator,
    shape: tuple[int, int, int],
    area_m: tuple[float, float],
    block_m: float,
    speed_m_s: float,
    dt_s: float,
) -> np.ndarray:
    """``[S, T, M, 2]`` positions (m) of vehicles driving at ``speed_m_s`` along the grid lines (wrapping at
    the edges), from hotspot-biased starts snapped onto the nearest line; ``shape = (S, T, M)``."""
    s, t, m = shape
    x_m, y_m = area_m
    n_hot = 3
    hot = rng.uniform(0.2, 0.8, size=(s, n_hot, 2)) * np.array([x_m, y_m])
    which = rng.integers(0, n_hot, size=(s, m))
    start = hot[np.arange(s)[:, None], which] + rng.normal(0.0, 0.12 * x_m, size=(s, m, 2))
    start = np.clip(start, 0.0, [x_m, y_m])
    horizontal = rng.random((s, m)) < 0.5
    # Snap the cross coordinate onto the nearest grid line.
    snapped = start.copy()
    snapped[..., 1] = np.where(horizontal, np.round(start[..., 1] / block_m) * block_m, start[..., 1])
    snapped[..., 0] = np.where(horizontal, start[..., 0], np.round(start[..., 0] / block_m) * block_m)
    direction = rng.choice([-1.0, 1.0], size=(s, m))
    steps = np.arange(t, dtype=np.float64)[None, :, None] * speed_m_s * dt_s
    along = np.where(horizontal, snapped[..., 0], snapped[..., 1])[:, None, :] + direction[:, None, :] * steps
    length = np.where(horizontal, x_m, y_m)[:, None, :]
    along = np.mod(along, length)
    pos = np.empty((s, t, m, 2), np.float64)
    pos[..., 0] = np.where(horizontal[:, None, :], along, snapped[:, None, :, 0])
    pos[..., 1] = np.where(horizontal[:, None, :], snapped[:, None, :, 1], along)
    return pos


def make_synthetic_trace(
    seed: int = 0,
    num_seeds: int = 2,
    num_frames: int = 120,
    num_slots: int = 100,
    area_m: tuple[float, float] = (900.0, 900.0),
    block_m: float = 100.0,
    dt_s: float = 10.0,
    mean_present: float = 0.8,
    speed_m_s: float = 10.0,
) -> TraceBank:
    """Return a deterministic synthetic :class:`TraceBank`.

    Shapes: ``positions [S, T, M, 2]`` with ``S = num_seeds``,
    ``T = num_frames``, ``M = num_slots``; ``K`` = junctions of the grid.
    """
    rng = np.random.default_rng(seed)
    s, t, m = num_seeds, num_frames, num_slots
    x_m, y_m = float(area_m[0]), float(area_m[1])
    pos = _grid_positions(rng, (s, t, m), (x_m, y_m), block_m, speed_m_s, dt_s)
    # Time-varying presence: a slow wave of the present share.
    phase = rng.uniform(0, 2 * np.pi, size=(s, 1, 1))
    share = np.clip(mean_present + 0.15 * np.sin(2 * np.pi * np.arange(t)[None, :, None] / t + phase), 0.05, 1.0)
    present = rng.random((s, t, m)) < share
    pos = np.where(present[..., None], pos, 0.0).astype(np.float32)
    speeds = np.where(present, speed_m_s, 0.0).astype(np.float32)
    ids = np.where(present, np.arange(m, dtype=np.int32)[None, None, :], -1).astype(np.int32)
    # Blocks: grid junctions, each with four half-streets of block_m / 2.
    jx = np.arange(0.0, x_m + 1e-6, block_m)
    jy = np.arange(0.0, y_m + 1e-6, block_m)
    centres = np.stack(np.meshgrid(jx, jy, indexing="ij"), -1).reshape(-1, 2).astype(np.float32)
    lane_len = np.full((centres.shape[0],), 4 * block_m, np.float32)  # 4 half-streets x 2 directions
    near = (np.abs(pos[:, :, :, None, :] - centres[None, None, None, :, :]) <= block_m / 2).all(-1)
    counts = (near & present[..., None]).sum(2).astype(np.float32)
    density = counts / lane_len
    segs = []
    for yv in jy:
        segs.append([[0.0, yv], [x_m, yv]])
    for xv in jx:
        segs.append([[xv, 0.0], [xv, y_m]])
    meta = {
        "schema_version": SCHEMA_VERSION,
        "scenario": "synthetic",
        "seed": seed,
        "dt_s": dt_s,
        "note": "synthetic Manhattan-grid traffic, not SUMO",
    }
    return TraceBank(
        positions=pos,
        present=present,
        speeds=speeds,
        vehicle_ids=ids,
        block_density=density.astype(np.float32),
        block_centres=centres,
        block_lane_length=lane_len,
        overflow=np.zeros((s,), np.int32),
        area=np.array([x_m, y_m], np.float32),
        bs_position=np.array([x_m / 2, y_m / 2], np.float32),
        road_segments=np.asarray(segs, np.float32),
        dt_s=float(dt_s),
        meta_json=json.dumps(meta, sort_keys=True),
    )
