"""The BS-only floor (``oracle.bs_only_params``): no UAV serves, not even a vehicle right below one."""

from __future__ import annotations

import jax.numpy as jnp

from jaxmec.agents import oracle
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.sim import lattice, physics
from jaxmec.sim.params import coverage_radius_sq_m2
from jaxmec.traces.synthetic import make_synthetic_trace


def test_bs_only_serves_no_vehicle_even_under_a_uav():
    """A vehicle right below a UAV (0 m horizontally) is in coverage with the real radius and out of it with
    ``bs_only_params`` (-1 m). Squaring the radius made -1 m cover every vehicle within 1 m: the grid10 N = 10
    BS-only floor offloaded 5e-5 of its vehicles before 2026-12-21."""
    bank = make_synthetic_trace(num_seeds=1, num_frames=4, num_slots=8)
    env = UAVMecEnv(EnvConfig(num_uavs=2, episode_slots=3), bank)
    params = env.default_params()
    cells = jnp.asarray([[3, 3, 1], [6, 2, 1]], jnp.int32)
    uav = lattice.cell_positions_m(env.config, cells, params)  # [2, 3]
    px, py = uav[:, 0], uav[:, 1]  # one vehicle under each UAV
    on = jnp.ones((2,), bool)
    _, ok = physics.eligible_uav_snr(env.config, uav, on, px, py, on, params)
    assert bool(ok[0, 0]) and bool(ok[1, 1])
    _, ok_bs = physics.eligible_uav_snr(env.config, uav, on, px, py, on, oracle.bs_only_params(params))
    assert not bool(ok_bs.any())
    # The greedy heuristic's coverage and the observation's shortage flag read the same signed square.
    assert float(coverage_radius_sq_m2(oracle.bs_only_params(params))) < 0.0
    assert float(coverage_radius_sq_m2(params)) == float(params.coverage_radius_m) ** 2
