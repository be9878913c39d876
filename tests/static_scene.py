"""The tiny static scene of the baseline tests (a helper module, not collected by pytest).

A *static* synthetic trace (vehicles that never move, all present) on a 4 x 4 x 1 lattice, where the best
UAV positions can be found by brute force; test_baselines.py and test_oracle_and_references.py use it,
through the fixtures ``scene1``, ``scene2`` and ``brute1`` of conftest.py.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.sim import lattice, physics
from jaxmec.sim.params import make_params
from jaxmec.traces.schema import SCHEMA_VERSION, TraceBank

AREA = 400.0


def static_trace(num_frames: int = 40) -> TraceBank:
    """One seed, vehicles at fixed positions every frame: a dense cluster, a smaller one, a few strays."""
    rng = np.random.default_rng(0)
    big = np.array([290.0, 110.0]) + rng.normal(0, 15, (10, 2))
    small = np.array([80.0, 320.0]) + rng.normal(0, 15, (5, 2))
    stray = rng.uniform(0, AREA, (3, 2))
    xy = np.clip(np.concatenate([big, small, stray]), 1.0, AREA - 1.0).astype(np.float32)
    m = xy.shape[0]
    pos = np.broadcast_to(xy, (1, num_frames, m, 2)).copy()
    present = np.ones((1, num_frames, m), bool)
    return TraceBank(
        positions=pos,
        present=present,
        speeds=np.zeros((1, num_frames, m), np.float32),
        vehicle_ids=np.broadcast_to(np.arange(m, dtype=np.int32), (1, num_frames, m)).copy(),
        block_density=np.zeros((1, num_frames, 1), np.float32),
        block_centres=np.array([[AREA / 2, AREA / 2]], np.float32),
        block_lane_length=np.array([400.0], np.float32),
        overflow=np.zeros((1,), np.int32),
        area=np.array([AREA, AREA], np.float32),
        bs_position=np.array([AREA / 2, AREA / 2], np.float32),
        road_segments=np.zeros((1, 2, 2), np.float32),
        dt_s=10.0,
        meta_json=json.dumps({"schema_version": SCHEMA_VERSION, "scenario": "static-test"}),
    )


def static_env(n: int, **kw) -> tuple[UAVMecEnv, object]:
    cfg = dict(
        num_uavs=n,
        lattice_xy=(4, 4),
        num_altitudes=1,
        raster_size=4,
        window_size=3,
        global_size=2,
        episode_slots=12,
        reward="mos",
        deployment="random",
    )
    cfg.update(kw)
    tr = static_trace()
    env = UAVMecEnv(EnvConfig(**cfg), tr)
    params = make_params(tr, num_altitudes=1, altitudes_m=(100.0,), bs_position_m=(10.0, 10.0), coverage_radius_m=150.0)
    return env, params


TOTAL_FNS_CACHE: dict = {}


def all_totals(env, params, cells_batch) -> np.ndarray:
    """Total MOS ``[K]`` of frame 1 for each configuration ``cells_batch [K, N, 3]`` (one jitted vmap per env)."""
    if id(env) not in TOTAL_FNS_CACHE:

        def total(c, p):
            return physics.simulate_slot(env.config, jax.random.PRNGKey(0), c, 0, 1, p).metrics["total_mos"]

        TOTAL_FNS_CACHE[id(env)] = (env, jax.jit(jax.vmap(total, in_axes=(0, None))))
    return np.asarray(TOTAL_FNS_CACHE[id(env)][1](jnp.asarray(cells_batch, jnp.int32), params))


def total_mos(env, params, cells) -> float:
    return float(all_totals(env, params, np.asarray(cells)[None])[0])


def brute_force_one_uav(scene: tuple[UAVMecEnv, object]) -> tuple[np.ndarray, np.ndarray]:
    """Every lattice cell ``[C, 3]`` and the total MOS ``[C]`` of one UAV there (frame 1)."""
    env, params = scene
    cand = lattice.all_cells(env.config.lattice)
    return cand, all_totals(env, params, cand[:, None, :])
