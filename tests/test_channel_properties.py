"""Tests of jaxmec.channel, continued: properties (hypothesis, derandomised: ranges, monotonicity,
finiteness) and differentiability (a small scene's total MOS w.r.t. a UAV position; every function
at its edge cases). The shared constants and the scene live in ``test_channel``."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from channel_cases import (
    GAMMA_TH,
    HYP_SETTINGS,
    LOS_MODELS,
    NF_U,
    P_BS,
    P_U,
    W_BS,
    W_U,
    X_SUB,
    all_finite,
    los_parameters,
    scene_metrics,
    scene_vehicles,
)
from hypothesis import given
from hypothesis import strategies as st

from jaxmec import channel as C

# ----------------------------------------------------------------------------
# Properties (hypothesis)
# ----------------------------------------------------------------------------
_liu = jax.jit(C.los_probability_liu)
_al_hourani = jax.jit(C.los_probability_al_hourani)
_a2g = jax.jit(C.air_to_ground_gain)
_bs_gain = jax.jit(C.bs_channel_gain)
_mos = jax.jit(C.mos_from_rate)

angles = st.floats(-90.0, 90.0, allow_nan=False)
distances = st.floats(1.0, 1e5, allow_nan=False)
rates = st.one_of(
    st.floats(0.0, 1e12, allow_nan=False),
    st.sampled_from([0.0, 1e-30, 1.0, 11680.0 / 0.1, 1e38]),
)


def _p_los(theta, los_model):
    if los_model == "liu":
        return float(_liu(theta))
    a, b, _, _ = C.AL_HOURANI_PRESETS[los_model]
    return float(_al_hourani(theta, a, b))


@HYP_SETTINGS
@given(los_model=st.sampled_from(LOS_MODELS), t1=angles, t2=angles)
def test_p_los_in_unit_interval_and_monotone(los_model, t1, t2):
    lo, hi = sorted((t1, t2))
    p_lo, p_hi = _p_los(lo, los_model), _p_los(hi, los_model)
    assert 0.0 <= p_lo <= 1.0
    assert 0.0 <= p_hi <= 1.0
    assert p_hi >= p_lo


@HYP_SETTINGS
@given(
    b1=st.floats(0.05, 2.0),
    b2=st.floats(0.05, 1.0),
    zeta=st.floats(0.0, 30.0),
    t1=angles,
    t2=angles,
)
def test_liu_with_parameters_monotone(b1, b2, zeta, t1, t2):
    lo, hi = sorted((t1, t2))
    p_lo, p_hi = float(_liu(lo, b1, b2, zeta)), float(_liu(hi, b1, b2, zeta))
    assert 0.0 <= p_lo <= p_hi <= 1.0
    if lo <= zeta:
        assert p_lo == 0.0


@pytest.mark.parametrize("los_model", LOS_MODELS)
def test_p_los_monotone_on_dense_grid(los_model):
    theta = np.linspace(-90.0, 90.0, 100_001, dtype=np.float32)
    if los_model == "liu":
        p = np.asarray(_liu(theta))
    else:
        a, b, _, _ = C.AL_HOURANI_PRESETS[los_model]
        p = np.asarray(_al_hourani(theta, a, b))
    assert p.min() >= 0.0 and p.max() <= 1.0
    assert np.all(np.diff(p) >= 0.0)


@HYP_SETTINGS
@given(los_model=st.sampled_from(LOS_MODELS), theta=st.floats(0.0, 90.0), d1=distances, d2=distances)
def test_air_to_ground_gain_decreasing_in_distance(los_model, theta, d1, d2):
    lo, hi = sorted((d1, d2))
    p_los, mu_los, mu_nlos = los_parameters(C, theta, los_model)
    g_lo = float(_a2g(lo, p_los, 2e9, 2.0, mu_los, mu_nlos))
    g_hi = float(_a2g(hi, p_los, 2e9, 2.0, mu_los, mu_nlos))
    assert 0.0 < g_hi <= g_lo
    if hi > lo * (1 + 1e-4):
        assert g_hi < g_lo


@HYP_SETTINGS
@given(d1=distances, d2=distances)
def test_bs_gain_decreasing_in_distance(d1, d2):
    lo, hi = sorted((d1, d2))
    g_lo, g_hi = float(_bs_gain(lo)), float(_bs_gain(hi))
    assert 0.0 < g_hi <= g_lo
    if hi > lo * (1 + 1e-4):
        assert g_hi < g_lo


@HYP_SETTINGS
@given(r1=rates, r2=rates)
def test_mos_in_range_and_monotone(r1, r2):
    lo, hi = sorted((r1, r2))
    m_lo, m_hi = float(_mos(lo)), float(_mos(hi))
    assert 1.0 <= m_lo <= m_hi <= 4.5


def test_mos_monotone_on_dense_grid():
    rate = np.concatenate([[0.0], np.geomspace(1e-3, 1e12, 200_000)]).astype(np.float32)
    mos = np.asarray(_mos(rate))
    assert mos.min() == 1.0 and mos.max() == 4.5
    assert np.all(np.diff(mos) >= 0.0)


def test_no_nan_or_inf_at_edges():
    big = np.float32(3e38)
    checks = {
        "horizontal_distance": C.horizontal_distance(0.0, 0.0),
        "distance_3d": C.distance_3d(0.0, 0.0),
        "elevation_deg": [C.elevation_deg(0.0, 0.0), C.elevation_deg(0.0, 100.0)],
        "bs_path_loss_db": C.bs_path_loss_db(0.0),
        "bs_channel_gain": C.bs_channel_gain(0.0),
        "bs_snr": C.bs_snr(0.0, P_BS, W_BS, 1e-20),
        "bs_rate_paper": [
            C.bs_rate_paper(0.0, P_BS, W_BS, 1e-20, 0, X_SUB),
            C.bs_rate_paper(1e-10, P_BS, W_BS, 1e-20, 0, X_SUB),
        ],
        "los_liu": [
            C.los_probability_liu(0.0),
            C.los_probability_liu(-90.0),
            C.los_probability_liu(90.0),
        ],
        "los_al_hourani": [
            C.los_probability_al_hourani(t, a, b)
            for a, b, _, _ in C.AL_HOURANI_PRESETS.values()
            for t in (-90.0, 0.0, 90.0)
        ],
        "air_to_ground_gain": [C.air_to_ground_gain(0.0, 0.0), C.air_to_ground_gain(0.0, 1.0)],
        "shared_rate": [C.shared_rate(W_U, 0.0, 0), C.shared_rate(W_U, big, 0)],
        "page_load_delay_s": [C.page_load_delay_s(r) for r in (0.0, 1e-30, 1e30, big)],
        "mos_from_rate": [C.mos_from_rate(r) for r in (0.0, 1e-30, 1e30, big, np.inf)],
        "mos_from_delay": [C.mos_from_delay(d) for d in (1e-30, 1e30)],
    }
    for name, value in checks.items():
        assert all_finite(value), name
    assert float(C.mos_from_rate(np.inf)) == 4.5


@HYP_SETTINGS
@given(
    dx=st.one_of(st.just(0.0), st.floats(-2000.0, 2000.0)),
    dy=st.one_of(st.just(0.0), st.floats(-2000.0, 2000.0)),
    h=st.floats(0.0, 300.0),
    los_model=st.sampled_from(LOS_MODELS),
)
def test_air_to_ground_chain_finite(dx, dy, h, los_model):
    horizontal = C.horizontal_distance(dx, dy)
    theta = C.elevation_deg(horizontal, h)
    p, mu_l, mu_n = los_parameters(C, theta, los_model)
    g = _a2g(C.distance_3d(horizontal, h), p, 2e9, 2.0, mu_l, mu_n)
    snr = C.snr_constant_psd(P_U, g, W_U, C.noise_psd_w_per_hz(NF_U))
    mos = C.mos_from_rate(C.shared_rate(W_U, snr, 1))
    assert all_finite([horizontal, theta, p, g, snr, mos])
    assert 0.0 <= float(theta) <= 90.0
    assert 1.0 <= float(mos) <= 4.5


# ----------------------------------------------------------------------------
# Differentiability
# ----------------------------------------------------------------------------
@functools.cache
def _scene_value_and_grad(los_model):
    veh, present = scene_vehicles()

    def total_mos(uav_xyh, p_uav, snr_th):
        metrics, _ = scene_metrics(C, jnp, uav_xyh[None, :], veh, present, los_model, p_uav, snr_th)
        return metrics.total_mos

    return jax.jit(jax.value_and_grad(total_mos))


def _scene_grad(los_model, p_uav, snr_th):
    vg = _scene_value_and_grad(los_model)
    return lambda uav: vg(uav, jnp.float32(p_uav), jnp.float32(snr_th))


@pytest.mark.parametrize("los_model", LOS_MODELS)
@pytest.mark.parametrize(
    "uav",
    [
        (700.0, 600.0, 100.0),  # exactly above vehicle 0
        (1000.0, 1000.0, 50.0),  # exactly above the vehicle at the BS foot
        (690.0, 600.0, 200.0),
        (0.0, 0.0, 50.0),  # nobody in coverage
    ],
)
def test_grad_total_mos_finite(los_model, uav):
    value, grad = _scene_grad(los_model, P_U, GAMMA_TH)(jnp.asarray(uav, jnp.float32))
    assert np.isfinite(float(value))
    assert all_finite(grad)


def test_grad_total_mos_is_informative():
    # A UAV near (not above) a served cluster: moving it changes the total MOS.
    value, grad = _scene_grad("liu", P_U, GAMMA_TH)(jnp.asarray([760.0, 640.0, 100.0]))
    assert np.isfinite(float(value)) and all_finite(grad)
    assert float(jnp.abs(grad).sum()) > 0.0


@pytest.mark.parametrize("p_uav", [1e-13, 1e-9])
def test_grad_total_mos_finite_when_rates_vanish(p_uav):
    # Threshold 0 (linear): every link is a candidate and UAV rates go to 0.
    for uav in [(700.0, 600.0, 100.0), (720.0, 650.0, 300.0)]:
        value, grad = _scene_grad("liu", p_uav, 0.0)(jnp.asarray(uav, jnp.float32))
        assert np.isfinite(float(value))
        assert all_finite(grad)


@HYP_SETTINGS
@given(
    xy=st.one_of(
        st.sampled_from([tuple(v) for v in scene_vehicles()[0].tolist()]),
        st.tuples(st.floats(0.0, 2000.0), st.floats(0.0, 2000.0)),
    ),
    h=st.sampled_from([50.0, 100.0, 150.0, 200.0]) | st.floats(1.5, 300.0),
    los_model=st.sampled_from(LOS_MODELS),
)
def test_grad_total_mos_finite_everywhere(xy, h, los_model):
    value, grad = _scene_grad(los_model, P_U, GAMMA_TH)(jnp.asarray([xy[0], xy[1], h], jnp.float32))
    assert np.isfinite(float(value))
    assert all_finite(grad)


# (function, args) at edge cases; the gradient w.r.t. every argument must be finite.
EDGE_CASES = [
    ("db_to_linear", (0.0,)),
    ("db_to_linear", (-300.0,)),
    ("linear_to_db", (1.0,)),
    ("dbm_to_watt", (0.0,)),
    ("noise_psd_w_per_hz", (0.0, -174.0)),
    ("horizontal_distance", (0.0, 0.0)),
    ("horizontal_distance", (0.0, 5.0)),
    ("distance_3d", (0.0, 100.0)),
    ("elevation_deg", (0.0, 100.0)),
    ("elevation_deg", (0.0, 0.0)),
    ("elevation_deg", (100.0, 0.0)),
    ("bs_path_loss_db", (0.0,)),
    ("bs_channel_gain", (0.0,)),
    ("bs_snr", (0.0, P_BS, W_BS, 1e-20, 0.0)),
    ("bs_rate_paper", (0.0, P_BS, W_BS, 1e-20, 0.0, 50.0)),
    ("bs_rate_paper", (1e-12, P_BS, W_BS, 1e-20, 50.0, 50.0)),
    ("los_probability_liu", (0.0, 0.36, 0.21, 0.0)),  # theta = zeta
    ("los_probability_liu", (7.0, 0.36, 0.21, 7.0)),  # theta = zeta
    ("los_probability_liu", (-10.0, 0.36, 0.21, 0.0)),
    ("los_probability_liu", (90.0, 1.0, 0.5, 0.0)),  # clipped at 1
    ("los_probability_al_hourani", (0.0, 27.23, 0.08)),
    ("los_probability_al_hourani", (90.0, 4.88, 0.43)),
    ("free_space_constant", (2e9,)),
    ("air_to_ground_gain", (0.0, 0.0, 2e9, 2.0, 2.0, 200.0)),
    ("air_to_ground_gain", (0.0, 1.0, 2e9, 2.0, 2.0, 200.0)),
    ("snr_constant_psd", (P_U, 0.0, W_U, 1e-20)),
    ("shared_rate", (W_U, 0.0, 0.0)),
    ("apply_outage", (0.0, 1.0, 1.0)),
    ("apply_outage", (5e6, 0.5, 1.0)),
    ("page_load_delay_s", (0.0, 0.1, 8e6, 11680.0)),
    ("page_load_delay_s", (1e12, 0.1, 8e6, 11680.0)),
    ("mos_from_delay", (1.0, 1.12, 4.6746)),
    ("mos_from_rate", (0.0, 0.1, 8e6, 11680.0, 1.12, 4.6746)),
    ("mos_from_rate", (1e-20, 0.1, 8e6, 11680.0, 1.12, 4.6746)),
    ("mos_from_rate", (2e6, 0.1, 8e6, 11680.0, 1.12, 4.6746)),
    ("mos_from_rate", (1e12, 0.1, 8e6, 11680.0, 1.12, 4.6746)),
]


def _edge_id(case):
    return f"{case[0]}{case[1]}"


@pytest.mark.parametrize("case", EDGE_CASES, ids=[_edge_id(c) for c in EDGE_CASES])
def test_grad_finite_at_edge_cases(case):
    name, args = case
    fn = getattr(C, name)
    args = tuple(jnp.float32(a) for a in args)
    grads = jax.grad(lambda *a: jnp.sum(fn(*a)), argnums=tuple(range(len(args))))(*args)
    assert all_finite(grads), grads


def test_grad_distance_3d_finite_at_zero_distance():
    grads = jax.grad(C.distance_3d, argnums=(0, 1))(jnp.float32(0.0), jnp.float32(0.0))
    assert all_finite(grads)


def test_grad_through_scene_geometry_above_vehicle():
    # d(horizontal)/d(x) at dx = dy = 0 is finite (smoothed norm), and so is the chain.
    def gain(x):
        horizontal = C.horizontal_distance(x, 0.0)
        theta = C.elevation_deg(horizontal, 98.5)
        return C.air_to_ground_gain(C.distance_3d(horizontal, 98.5), C.los_probability_liu(theta))

    g = jax.grad(gain)(jnp.float32(0.0))
    assert np.isfinite(float(g))
