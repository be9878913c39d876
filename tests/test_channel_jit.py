"""jaxmec.channel under jit / vmap / broadcasting: every public function gives the same values on batched
inputs, jitted, as on each element (the function list and helpers are shared with test_channel.py)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from channel_cases import FUNCTIONS, as_f32, case_rng

from jaxmec import channel as C


def _u(rng, shape, lo, hi):
    return as_f32(rng.uniform(lo, hi, shape))


# name -> args builder for a given leading batch shape.
ARG_BUILDERS = {
    "db_to_linear": lambda g, s: (_u(g, s, -100, 50),),
    "linear_to_db": lambda g, s: (_u(g, s, 1e-6, 1e3),),
    "dbm_to_watt": lambda g, s: (_u(g, s, -100, 50),),
    "noise_psd_w_per_hz": lambda g, s: (_u(g, s, 0, 12), _u(g, s, -180, -170)),
    "horizontal_distance": lambda g, s: (_u(g, s, -500, 500), _u(g, s, -500, 500)),
    "distance_3d": lambda g, s: (_u(g, s, 0, 2000), _u(g, s, 1, 300)),
    "elevation_deg": lambda g, s: (_u(g, s, 0, 2000), _u(g, s, 1, 300)),
    "bs_path_loss_db": lambda g, s: (_u(g, s, 20, 3000),),
    "bs_channel_gain": lambda g, s: (_u(g, s, 20, 3000),),
    "bs_snr": lambda g, s: (
        _u(g, s, 20, 3000),
        _u(g, s, 10, 40),
        _u(g, s, 1e6, 2e7),
        _u(g, s, 1e-20, 1e-19),
        _u(g, s, -10, 10),
    ),
    "bs_rate_paper": lambda g, s: (
        _u(g, s, 1e-14, 1e-10),
        _u(g, s, 10, 40),
        _u(g, s, 1e6, 2e7),
        _u(g, s, 1e-20, 1e-19),
        as_f32(g.integers(0, 100, s)),
        as_f32(g.integers(10, 60, s)),
    ),
    "los_probability_liu": lambda g, s: (
        _u(g, s, -5, 90),
        _u(g, s, 0.1, 1),
        _u(g, s, 0.1, 0.5),
        _u(g, s, 0, 10),
    ),
    "los_probability_al_hourani": lambda g, s: (
        _u(g, s, 0, 90),
        _u(g, s, 4, 28),
        _u(g, s, 0.05, 0.5),
    ),
    "free_space_constant": lambda g, s: (_u(g, s, 1e9, 6e9),),
    "air_to_ground_gain": lambda g, s: (
        _u(g, s, 1, 2000),
        _u(g, s, 0, 1),
        _u(g, s, 1e9, 6e9),
        _u(g, s, 2, 3),
        _u(g, s, 1, 3),
        _u(g, s, 10, 300),
    ),
    "snr_constant_psd": lambda g, s: (
        _u(g, s, 0.1, 2),
        _u(g, s, 1e-14, 1e-8),
        _u(g, s, 1e6, 1e7),
        _u(g, s, 1e-20, 1e-19),
    ),
    "shared_rate": lambda g, s: (
        _u(g, s, 1e6, 1e7),
        _u(g, s, 0, 1e3),
        as_f32(g.integers(0, 20, s)),
    ),
    "apply_outage": lambda g, s: (
        _u(g, s, 0, 1e8),
        as_f32(g.choice([0.5, 1.0, 2.0], s)),
        as_f32(g.choice([1.0, 2.0], s)),
    ),
    "page_load_delay_s": lambda g, s: (
        as_f32(10 ** g.uniform(0, 9, s)),
        _u(g, s, 0.05, 0.2),
        _u(g, s, 1e6, 1e7),
        _u(g, s, 8000, 12000),
    ),
    "mos_from_delay": lambda g, s: (_u(g, s, 0.01, 100), _u(g, s, 1, 1.2), _u(g, s, 4, 5)),
    "mos_from_rate": lambda g, s: (
        as_f32(10 ** g.uniform(0, 9, s)),
        _u(g, s, 0.05, 0.2),
        _u(g, s, 1e6, 1e7),
        _u(g, s, 8000, 12000),
        _u(g, s, 1, 1.2),
        _u(g, s, 4, 5),
    ),
    "associate_max_snr": lambda g, s: (
        as_f32(g.choice([0.5, 1.0, 2.0, 4.0], (*s, 4, 7))),
        g.random((*s, 4, 7)) < 0.7,
        as_f32(g.choice([0.0, 1.0], (*s, 1, 1))),
    ),
    "slot_metrics": lambda g, s: (
        _u(g, (*s, 7), 1, 4.5),
        g.random((*s, 7)) < 0.7,
        as_f32(np.eye(4, 7)[g.integers(0, 4, (*s, 7))].swapaxes(-1, -2) * (g.random((*s, 1, 7)) < 0.8)),
    ),
}


def test_arg_builders_cover_all_functions():
    assert set(ARG_BUILDERS) == set(FUNCTIONS)


def _assert_tree_close(a, b, rtol=1e-5):
    leaves_a, leaves_b = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(leaves_a) == len(leaves_b)
    for x, y in zip(leaves_a, leaves_b, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.shape == y.shape
        np.testing.assert_allclose(x, y, rtol=rtol, atol=1e-30)


@pytest.mark.parametrize("name", FUNCTIONS)
def test_jit_vmap_broadcast(name):
    fn = getattr(C, name)
    args = ARG_BUILDERS[name](case_rng("jit" + name), (2, 3))  # two leading batch axes
    n_rest = len(args) - 1

    @jax.jit
    def transformed(*args):
        # Broadcasting: the first argument carries an extra leading axis, the others not.
        mixed = (args[0], *(a[0] for a in args[1:]))
        return {
            "jit": fn(*args),
            "vmap": jax.vmap(fn)(*args),
            "vmap2": jax.vmap(jax.vmap(fn))(*args),
            "broadcast": fn(*mixed),
            "broadcast_vmap": jax.vmap(fn, in_axes=(0,) + (None,) * n_rest)(*mixed),
            "single": fn(*(a[1, 2] for a in args)),  # no batch axis at all
        }

    eager = fn(*args)
    out = transformed(*args)
    for form in ("jit", "vmap", "vmap2"):
        _assert_tree_close(out[form], eager)
    want = out["broadcast_vmap"]
    got = jax.tree.map(lambda g, w: np.broadcast_to(np.asarray(g), np.shape(w)), out["broadcast"], want)
    _assert_tree_close(got, want)
    _assert_tree_close(out["single"], jax.tree.map(lambda x: x[1, 2], eager))
