"""The BS-only floor (``oracle.bs_only_params``): no UAV serves, not even a vehicle right below one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.agents import oracle
from jaxmec.env import EnvConfig, UAVMecEnv
from jaxmec.sim import lattice, physics
from jaxmec.sim.params import coverage_radius_sq_m2
from jaxmec.sim.reference.env_np import NumpyUAVMecEnv
from jaxmec.traces.synthetic import make_synthetic_trace


def test_bs_only_serves_no_vehicle_even_under_a_uav():
    """A vehicle right below a UAV (0 m horizontally) is in coverage with the real radius and out of it with
    ``bs_only_params`` (-1 m). The coverage test compares with the signed square ``r |r|``: squaring the radius
    would make -1 m cover every vehicle within 1 m of a UAV, and the BS-only floor would offload some vehicles."""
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


def test_numpy_reference_shortage_flag_reads_the_signed_square():
    """The NumPy reference's shortage flag (a short block within the coverage radius of the UAV) covers nothing
    with a negative radius either, and agrees with the JAX env's: a short block right under UAV 0 is flagged with
    the real radius and not with -1 m (``r ** 2`` would flag it)."""
    bank = make_synthetic_trace(num_seeds=1, num_frames=4, num_slots=8)
    env = UAVMecEnv(EnvConfig(num_uavs=2, episode_slots=3), bank)
    params = env.default_params().replace(shortage_density=jnp.asarray(-1.0, jnp.float32))  # every block short
    cells = np.asarray([[[3, 3, 1], [6, 2, 1]]])
    under = np.asarray(lattice.cell_positions_m(env.config, jnp.asarray(cells[0]), params))[0, :2]
    blocks = np.asarray(params.trace.block_centres).copy()
    blocks[:] = [1e5, 1e5]  # every block far away but one, right under UAV 0
    blocks[0] = under
    params = params.replace(trace=params.trace.replace(block_centres=jnp.asarray(blocks, jnp.float32)))
    uav1 = np.asarray(lattice.cell_positions_m(env.config, jnp.asarray(cells[0]), params))[1, :2]
    uav1_near = float(np.hypot(*(uav1 - under)) <= float(params.coverage_radius_m))
    for p, expect in ((params, [1.0, uav1_near]), (oracle.bs_only_params(params), [0.0, 0.0])):
        obs, _ = env.reset_to(jax.random.PRNGKey(0), jnp.asarray(cells[0]), jnp.asarray(0), jnp.asarray(0), p)
        np.testing.assert_array_equal(np.asarray(obs.vector[:, 5]), expect)
        for vectorised in (False, True):  # the reference's two observation paths
            ref = NumpyUAVMecEnv(env.config, p, vectorised_obs=vectorised)
            robs, _ = ref.reset_to(cells, np.zeros(1, int), np.zeros(1, int))
            np.testing.assert_array_equal(robs["vector"][0, :, 5], expect, err_msg=f"vectorised_obs={vectorised}")
