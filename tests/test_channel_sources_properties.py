"""Properties (hypothesis) and gradients of the UAV -> vehicle channel models other than the default
(Al-Hourani et al. 2014, 3GPP TR 36.777 Annex B; docs/model.md): P_LoS monotone in elevation and height,
path loss increasing with distance, finite gradients at the validity edges. Hand-computed points, the
NumPy reference and the configuration boundary are in ``test_channel_sources.py``.
"""

from __future__ import annotations

import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from channel_cases import HYP_SETTINGS, all_finite
from hypothesis import given
from hypothesis import strategies as st

from jaxmec import channel as C

PRESETS = list(C.AL_HOURANI_PRESETS)
SCENARIOS = list(C.TR36777_SCENARIOS)
H_VEH = 1.5


# ----------------------------------------------------------------------------
# Properties (hypothesis) and gradients
# ----------------------------------------------------------------------------
_tr_p = {s: jax.jit(functools.partial(C.tr36777_los_probability, scenario=s)) for s in SCENARIOS}
_tr_g = {s: jax.jit(functools.partial(C.tr36777_gain, scenario=s)) for s in SCENARIOS}
_ah_p = jax.jit(C.los_probability_al_hourani)
_ah_pl = jax.jit(C.al_hourani_path_loss_db)


@HYP_SETTINGS
@given(preset=st.sampled_from(PRESETS), t1=st.floats(0.0, 90.0), t2=st.floats(0.0, 90.0))
def test_al_hourani_p_los_monotone_in_elevation(preset, t1, t2):
    lo, hi = sorted((t1, t2))
    a, b, _, _ = C.AL_HOURANI_PRESETS[preset]
    assert 0.0 <= float(_ah_p(lo, a, b)) <= float(_ah_p(hi, a, b)) <= 1.0


@HYP_SETTINGS
@given(scenario=st.sampled_from(SCENARIOS), h=st.floats(1.0, 400.0), t1=st.floats(0.5, 90.0), t2=st.floats(0.5, 90.0))
def test_tr36777_p_los_monotone_in_elevation(scenario, h, t1, t2):
    # At a fixed UAV height a higher elevation is a shorter horizontal distance.
    lo, hi = sorted((t1, t2))
    far, near = (h - H_VEH) / math.tan(math.radians(lo)), (h - H_VEH) / math.tan(math.radians(hi))
    assert 0.0 <= float(_tr_p[scenario](far, h)) <= float(_tr_p[scenario](near, h)) + 1e-6 <= 1.0 + 1e-6


@HYP_SETTINGS
@given(
    scenario=st.sampled_from(SCENARIOS), d2d=st.floats(0.0, 8000.0), h1=st.floats(1.0, 400.0), h2=st.floats(1.0, 400.0)
)
def test_tr36777_p_los_non_decreasing_in_height(scenario, d2d, h1, h2):
    lo, hi = sorted((h1, h2))
    assert float(_tr_p[scenario](d2d, lo)) <= float(_tr_p[scenario](d2d, hi)) + 1e-6


@HYP_SETTINGS
@given(
    model=st.sampled_from(["al-hourani/" + p for p in PRESETS] + SCENARIOS),
    h=st.floats(10.0, 300.0),
    r1=st.floats(0.0, 5000.0),
    r2=st.floats(0.0, 5000.0),
)
def test_path_loss_increasing_with_distance_at_fixed_height(model, h, r1, r2):
    lo, hi = sorted((r1, r2))

    def loss(r):
        d3d = math.hypot(r, h - H_VEH)
        if model.startswith("al-hourani/"):
            theta = math.degrees(math.atan2(h - H_VEH, r))
            return float(_ah_pl(d3d, theta, *C.AL_HOURANI_PRESETS[model.split("/")[1]]))
        return -10.0 * math.log10(float(_tr_g[model](r, d3d, h)))

    assert loss(hi) >= loss(lo) - 1e-3
    if hi > lo + 50.0:
        assert loss(hi) > loss(lo)


GRAD_EDGES = [
    # Al-Hourani: elevation at 0 and 90 deg, the 1 m distance clamp.
    ("al_hourani_gain", (1.0, 0.0, 9.61, 0.16, 1.0, 20.0, 2e9)),
    ("al_hourani_gain", (100.0, 90.0, 27.23, 0.08, 2.3, 34.0, 2e9)),
    ("al_hourani_gain", (0.0, 45.0, 4.88, 0.43, 0.1, 21.0, 2e9)),
    ("al_hourani_path_loss_db", (0.5, 90.0, 12.08, 0.11, 1.6, 23.0, 2e9)),
    ("al_hourani_coverage_radius_m", (110.0, 0.0, 9.61, 0.16, 1.0, 20.0, 2e9)),
    ("al_hourani_coverage_radius_m", (110.0, 90.0, 9.61, 0.16, 1.0, 20.0, 2e9)),
]
TR_GRAD_EDGES = [
    # (d_2D, d_3D, h): heights at and beyond the TR's limits, d_2D = 0 and = d1 (UMa h = 50: 81.526 m).
    (0.0, 0.0, 1.0),
    (0.0, 20.0, 22.5),
    (81.5262, 94.8, 50.0),
    (500.0, 510.0, 10.0),
    (500.0, 510.0, 40.0),
    (500.0, 510.0, 100.0),
    (500.0, 600.0, 300.0),
    (500.0, 600.0, 400.0),
    (1e4, 1e4, 150.0),
]


@pytest.mark.parametrize("case", GRAD_EDGES, ids=[f"{n}{i}" for i, (n, _) in enumerate(GRAD_EDGES)])
def test_al_hourani_grad_finite_at_edges(case):
    name, args = case
    fn = getattr(C, name)
    args = tuple(jnp.float32(a) for a in args)
    grads = jax.grad(lambda *a: jnp.sum(fn(*a)), argnums=tuple(range(len(args))))(*args)
    assert all_finite(grads), grads


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tr36777_grad_finite_at_edges(scenario):
    fns = {
        "gain": lambda d2, d3, h: jnp.log(C.tr36777_gain(d2, d3, h, 2e9, scenario)),
        "p_los": lambda d2, d3, h: C.tr36777_los_probability(d2, h, scenario),
        "los": lambda d2, d3, h: C.tr36777_los_path_loss_db(d3, h, 2e9, scenario),
        "nlos": lambda d2, d3, h: C.tr36777_nlos_path_loss_db(d3, h, 2e9, scenario),
    }
    for name, fn in fns.items():
        grad = jax.jit(jax.grad(fn, argnums=(0, 1, 2)))
        for point in TR_GRAD_EDGES:
            g = grad(*(jnp.float32(x) for x in point))
            assert all_finite(g), (name, point, g)
            assert np.isfinite(float(fn(*point))), (name, point)
