"""The metric frame (``EnvConfig.frame = "metric"``): a lattice of fixed metres per map, an egocentric
observation that does not depend on the map's size, shape or place, and moves, deployments, references and
the oracle that keep to each map's own cells."""

from __future__ import annotations

import dataclasses
import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmec.agents import oracle, reference
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.errors import ConfigError
from jaxmec.experiment.policyfile import observation_spec
from jaxmec.sim import egocentric, lattice
from jaxmec.sim.params import map_view
from jaxmec.traces.multimap import combine_banks
from jaxmec.traces.schema import SCHEMA_VERSION, TraceBank
from jaxmec.traces.synthetic import make_synthetic_trace

METRIC = dict(frame="metric", global_size=9, num_altitudes=1, episode_slots=10)


def scene(area: tuple[float, float], xy: np.ndarray, bs: tuple[float, float], frames: int = 12) -> TraceBank:
    """One seed of vehicles standing at ``xy [M, 2]`` (m) on a map of sides ``area``, the BS at ``bs``."""
    m = xy.shape[0]
    return TraceBank(
        positions=np.broadcast_to(xy.astype(np.float32), (1, frames, m, 2)).copy(),
        present=np.ones((1, frames, m), bool),
        speeds=np.zeros((1, frames, m), np.float32),
        vehicle_ids=np.broadcast_to(np.arange(m, dtype=np.int32), (1, frames, m)).copy(),
        block_density=np.zeros((1, frames, 1), np.float32),
        block_centres=np.array([[area[0] / 2, area[1] / 2]], np.float32),
        block_lane_length=np.array([100.0], np.float32),
        overflow=np.zeros((1,), np.int32),
        area=np.array(area, np.float32),
        bs_position=np.array(bs, np.float32),
        road_segments=np.zeros((1, 2, 2), np.float32),
        dt_s=10.0,
        meta_json=json.dumps({"schema_version": SCHEMA_VERSION, "scenario": "metric-test"}),
    )


def observe_at(bank: TraceBank, cell: tuple[int, int], **kw: object) -> tuple[UAVMecEnv, object]:
    env = UAVMecEnv(EnvConfig(num_uavs=1, **{**METRIC, **kw}), bank)
    params = env.default_params()
    obs, _ = env.reset_to(jax.random.PRNGKey(0), jnp.array([[cell[0], cell[1], 0]]), 0, 0, params)
    return env, obs


# --------------------------------------------------------------------------- geometry
def test_extent_is_the_rounded_cells_centred_on_the_map() -> None:
    bank = scene((1003.2, 149.0), np.array([[10.0, 10.0]]), (500.0, 70.0))
    env = UAVMecEnv(EnvConfig(**METRIC), bank)
    geo = lattice.geometry(env.config, env.default_params())
    assert env.config.lattice_xy == (10, 1)
    np.testing.assert_array_equal(np.asarray(geo.extent), [10, 1])
    np.testing.assert_allclose(np.asarray(geo.origin_m), [1.6, (149.0 - 100.0) / 2], atol=1e-4)
    np.testing.assert_allclose(np.asarray(geo.cell_m), [100.0, 100.0])
    assert lattice.metric_lattice_xy([[1003.2, 149.0], [2050.0, 300.0]], 100.0) == (21, 3)


def test_a_small_map_in_a_padded_lattice_masks_the_padding() -> None:
    small = scene((300.0, 200.0), np.array([[150.0, 100.0]]), (150.0, 100.0))
    big = scene((800.0, 600.0), np.array([[400.0, 300.0]]), (400.0, 300.0))
    maps = combine_banks([small, big], ["small", "big"])
    env = UAVMecEnv(EnvConfig(num_uavs=2, **METRIC), maps)
    params = env.default_params()
    assert env.config.lattice_xy == (8, 6)
    view = map_view(params, jnp.int32(0))  # the small map: 3 x 2 cells
    mask = lattice.action_mask(env.config, jnp.array([[2, 1, 0], [0, 0, 0]]), view)
    moves = lattice.action_deltas(env.config)
    for a, (dx, dy, _) in enumerate(np.asarray(moves)):
        assert bool(mask[0, a]) == (0 <= 2 + dx <= 2 and 0 <= 1 + dy <= 1)
        assert bool(mask[1, a]) == (0 <= dx and 0 <= dy)
    with pytest.raises(ConfigError, match="pass the env params"):
        lattice.action_mask(env.config, jnp.zeros((2, 3), jnp.int32))


@functools.cache
def random_walk(deployment: str):
    """A jitted ``key -> [25] bool``: a reset and 25 slots of random moves over a small and a large map, True
    where every UAV is on its map's own cells (one compile per deployment)."""
    small = make_synthetic_trace(seed=1, num_seeds=2, num_frames=30, num_slots=40, area_m=(420.0, 260.0))
    big = make_synthetic_trace(seed=2, num_seeds=2, num_frames=30, num_slots=40, area_m=(1100.0, 700.0))
    env = UAVMecEnv(EnvConfig(num_uavs=3, deployment=deployment, **METRIC), combine_banks([small, big], ["s", "b"]))
    params = env.default_params()

    def body(state: object, k: jax.Array) -> tuple[object, jax.Array]:
        acts = jax.random.randint(k, (3,), 0, env.num_actions)
        _, state, *_ = env.step(k, state, acts, params)
        extent = lattice.geometry(env.config, map_view(params, state.trace_seed)).extent
        return state, (state.uav_cell[:, :2] < extent).all() & (state.uav_cell >= 0).all()

    def walk(key: jax.Array) -> jax.Array:
        _, state = env.reset(key, params)
        return jax.lax.scan(body, state, jax.random.split(key, 25))[1]

    return jax.jit(walk)


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 2**16), deployment=st.sampled_from(["margin", "random", "kmeans"]))
def test_every_move_and_deployment_keeps_to_the_maps_own_cells(seed: int, deployment: str) -> None:
    assert bool(random_walk(deployment)(jax.random.PRNGKey(seed)).all())


def test_greedy_and_oracle_pick_cells_on_the_map() -> None:
    small = make_synthetic_trace(seed=4, num_seeds=1, num_frames=20, num_slots=30, area_m=(300.0, 300.0))
    big = make_synthetic_trace(seed=5, num_seeds=1, num_frames=20, num_slots=30, area_m=(900.0, 900.0))
    env = UAVMecEnv(EnvConfig(num_uavs=3, **METRIC), combine_banks([small, big], ["s", "b"]))
    params = env.default_params()
    view = map_view(params, jnp.int32(0))
    cells = oracle.oracle_cells(env.config, jax.random.PRNGKey(0), jnp.int32(0), jnp.int32(3), params)
    assert (np.asarray(cells)[:, :2] < 3).all()
    frame = view.trace.positions[0, 3], view.trace.present[0, 3]
    target = reference.greedy_targets(env.config, jnp.zeros((3, 3), jnp.int32), *frame, view)
    assert (np.asarray(target) < 3).all()


# --------------------------------------------------------------------------- observation
def test_the_observation_does_not_depend_on_the_maps_size_or_place() -> None:
    """The same vehicles and BS around a UAV on two maps of other sizes: the same observation."""
    rng = np.random.default_rng(0)
    offsets = rng.uniform(-850.0, 850.0, (40, 2))
    bs_offset = np.array([-310.0, 520.0])
    obs = []
    for area, cell in (((2000.0, 2000.0), (9, 9)), ((3000.0, 2200.0), (14, 10))):
        uav = (np.array(cell) + 0.5) * 100.0
        bank = scene(area, uav + offsets, tuple(uav + bs_offset))
        obs.append(observe_at(bank, cell)[1])
    for field in ("local", "global_map", "vector", "action_mask"):
        np.testing.assert_array_equal(np.asarray(getattr(obs[0], field)), np.asarray(getattr(obs[1], field)), field)


def test_local_window_counts_vehicles_and_the_map_edge_by_hand() -> None:
    """A 400 x 400 m map, the UAV in cell (0, 0): raster cells of 50 m, the UAV at the corner of raster cell
    (1, 1), which is the window's centre; the window's lower 4 rows and columns lie off the map."""
    xy = np.array([[75.0, 75.0], [75.0, 80.0], [120.0, 30.0], [390.0, 390.0]])
    _, obs = observe_at(scene((400.0, 400.0), xy, (200.0, 200.0)), (0, 0), window_size=11)
    local = np.asarray(obs.local[0])
    c = 5  # the centre: raster cell (1, 1)
    assert local[c, c, 0] == 2.0 and local[c + 1, c - 1, 0] == 1.0
    assert local[..., 0].sum() == 3.0  # (390, 390) is raster cell (7, 7): beyond the window
    assert local[c, c, 2] == 0.0  # the own UAV is not an "other UAV"
    on = local[..., 3]
    assert on[: c - 1].sum() == 0 and on[:, : c - 1].sum() == 0 and on[c - 1 :, c - 1 :].all()
    np.testing.assert_allclose(np.asarray(obs.vector[0, :2]), [(200.0 - 50.0) / 1000.0] * 2)


def test_global_map_is_centred_pooled_and_sensed() -> None:
    xy = np.array([[1050.0, 1050.0], [1060.0, 1140.0], [1650.0, 1050.0]])
    bank = scene((2100.0, 2100.0), xy, (100.0, 100.0))
    _, obs = observe_at(bank, (10, 10), global_pool=4)  # the UAV at (1050, 1050), global cells of 200 m
    g = np.asarray(obs.global_map[0])
    assert g[4, 4, 0] == 2.0 / 4 and g[7, 4, 0] == 1.0 / 4 and g[..., 0].sum() == 3.0 / 4
    assert g[..., 3].min() == 1.0  # +-900 m around the UAV lie on the map
    _, part = observe_at(bank, (10, 10), global_pool=4, observe_others=False)
    gp = np.asarray(part.global_map[0])
    assert gp[4, 4, 0] == 2.0 / 4 and gp[7, 4, 0] == 0.0  # 600 m away: beyond the default sensing range
    assert gp[..., 3].min() == 1.0


# --------------------------------------------------------------------------- errors and the policy spec
def test_metric_config_errors_name_the_field() -> None:
    with pytest.raises(ConfigError, match="global_size"):
        EnvConfig(frame="metric", global_size=4)
    with pytest.raises(ConfigError, match="reward"):
        EnvConfig(frame="metric", global_size=5, reward="monitoring")
    with pytest.raises(ConfigError, match="frame"):
        EnvConfig(frame="lattice")


def test_tabular_learners_need_the_area_frame() -> None:
    from jaxmec.agents import qlearning

    env = UAVMecEnv(EnvConfig(num_uavs=2, **METRIC), make_synthetic_trace(num_frames=20, num_slots=20))
    with pytest.raises(ConfigError, match="env.frame: qlearning"):
        qlearning.build(env, env.default_params(), 1000, qlearning.QLearningConfig())


def test_the_metric_spec_leaves_the_lattice_to_the_map() -> None:
    spec = observation_spec(EnvConfig(**METRIC))
    assert "lattice_xy" not in spec["env_fields"] and spec["env_fields"]["cell_m"] == 100.0
    assert spec["channels"][3] == "on_map" and spec["vector_features"][:2] == ["bs_dx", "bs_dy"]
    assert spec["fields"]["global_map"]["shape"] == [5, 9, 9, 4]
    area_spec = observation_spec(dataclasses.replace(EnvConfig(), frame="area"))
    assert "lattice_xy" in area_spec["env_fields"] and "frame" not in area_spec["env_fields"]
    assert egocentric.raster_shape(EnvConfig(lattice_xy=(7, 3), **METRIC)) == (14, 6)
