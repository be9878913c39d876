"""Tests of jaxmec.channel (docs/model.md: Channels, Association and rates, QoE (MOS)).

* the model's check values (MOS, BS path loss, K0, Al-Hourani presets, noise);
* JAX (float32) against the NumPy reference on random inputs: ``test_channel_reference.py``;
* properties (hypothesis) and differentiability: ``test_channel_properties.py``;
* jit / vmap / broadcasting invariance: ``test_channel_jit.py``;
* max-SNR association and slot metrics on hand-made cases: ``test_channel_association.py``.

The shared constants, the small scene and the helpers are in ``channel_cases.py``.
"""

from __future__ import annotations

import functools
import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from channel_cases import (
    FUNCTIONS,
    GAMMA_TH,
    HYP_SETTINGS,
    LOS_MODELS,
    P_BS,
    SLOT_FIELDS,
    W_BS,
    X_SUB,
    as_f32,
    assert_close,
    case_rng,
    scene_metrics,
)
from hypothesis import given
from hypothesis import strategies as st

from jaxmec import channel as C
from jaxmec.sim.channel.rates import shared_rate_from_log1p_snr
from jaxmec.sim.reference import channel_np as R


# ----------------------------------------------------------------------------
# API surface
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", FUNCTIONS)
def test_reference_has_same_signature(name):
    sig_jax = inspect.signature(getattr(C, name))
    sig_np = inspect.signature(getattr(R, name))
    assert list(sig_jax.parameters) == list(sig_np.parameters)
    for p_jax, p_np in zip(sig_jax.parameters.values(), sig_np.parameters.values(), strict=True):
        if p_jax.default is inspect.Parameter.empty:
            assert p_np.default is inspect.Parameter.empty, p_jax.name
        else:
            assert math.isclose(p_jax.default, p_np.default, rel_tol=1e-12), p_jax.name


def test_al_hourani_presets_match_model():
    want = {
        "suburban": (4.88, 0.43, 0.1, 21.0),
        "urban": (9.61, 0.16, 1.0, 20.0),
        "dense-urban": (12.08, 0.11, 1.6, 23.0),
        "high-rise": (27.23, 0.08, 2.3, 34.0),
    }
    assert R.AL_HOURANI_PRESETS == want
    assert set(C.AL_HOURANI_PRESETS) == set(want)
    for name, (a, b, eta_los_db, eta_nlos_db) in want.items():
        preset = C.AL_HOURANI_PRESETS[name]
        assert tuple(preset) == (a, b, eta_los_db, eta_nlos_db)
        assert (preset.a, preset.b, preset.eta_los_db, preset.eta_nlos_db) == tuple(preset)


# ----------------------------------------------------------------------------
# The model's check values (docs/model.md)
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
@pytest.mark.parametrize("rate, mos", [(1e6, 2.28), (5e6, 3.76), (10e6, 4.18)])
def test_mos_check_values(m, rate, mos):
    assert round(float(m.mos_from_rate(rate)), 2) == mos


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_outage_gives_mos_one(m):
    assert float(m.mos_from_rate(0.0)) == 1.0
    # A link below gamma_th carries nothing, hence MOS 1; at the threshold it carries.
    rate = m.apply_outage(np.float32(5e6), np.float32(0.99), GAMMA_TH)
    assert float(rate) == 0.0
    assert float(m.mos_from_rate(rate)) == 1.0
    assert float(m.apply_outage(np.float32(5e6), np.float32(1.0), GAMMA_TH)) == 5e6


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_mos_saturates_and_floors(m):
    assert float(m.mos_from_rate(1e9)) == 4.5
    assert float(m.mos_from_rate(1e3)) == 1.0
    assert float(m.mos_from_delay(1e-6)) == 4.5
    assert float(m.mos_from_delay(1e6)) == 1.0
    assert float(m.mos_from_delay(1.0)) == 4.5  # ln 1 = 0 -> C2 = 4.67, clipped
    assert_close(m.mos_from_delay(math.exp(1.0)), 4.6746 - 1.120, rtol=1e-6)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_page_load_delay_hand_computed(m):
    # At 1 Mb/s: L1 = log2(1e6 * 0.1 / 11680 + 1) - 1, L2 = log2(8e6 / 23360 + 1) - 1, L = L1.
    r, rtt, fs, mss = 1e6, 0.1, 8e6, 11680.0
    l1 = math.log2(r * rtt / mss + 1) - 1
    l2 = math.log2(fs / (2 * mss) + 1) - 1
    assert 0 < l1 < l2
    want = 3 * rtt + fs / r + l1 * (mss / r + rtt) - 2 * mss * (2**l1 - 1) / r
    assert_close(m.page_load_delay_s(r), want, rtol=1e-5)
    # Far above the slow-start limit L = L2 and FS/r cancels the last term exactly.
    r = 1e12
    assert_close(m.page_load_delay_s(r), 3 * rtt + l2 * (mss / r + rtt), rtol=1e-4)
    # Below MSS/RTT there is no slow-start round: d = 3 RTT + FS / r.
    r = 1e5
    assert_close(m.page_load_delay_s(r), 3 * rtt + fs / r, rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_bs_path_loss_check_values(m):
    assert_close(m.bs_path_loss_db(1000.0), 128.1, rtol=1e-6)
    assert_close(m.bs_path_loss_db(2000.0), 128.1 + 37.6 * math.log10(2.0), rtol=1e-6)
    assert_close(m.bs_path_loss_db(100.0), 128.1 - 37.6, rtol=1e-6)
    assert_close(m.bs_channel_gain(1000.0), 10.0**-12.81, rtol=1e-5)
    assert_close(m.bs_channel_gain(100.0), 10.0 ** (-(128.1 - 37.6) / 10), rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_free_space_constant_at_2ghz(m):
    k0 = (4 * math.pi * 2e9 / 299_792_458.0) ** 2
    assert_close(m.free_space_constant(2e9), k0, rtol=1e-6)
    assert abs(k0 - 7028.2) < 0.1
    # Free-space loss at 1 m, 2 GHz: 38.47 dB.
    assert_close(m.linear_to_db(m.free_space_constant(2e9)), 38.468, rtol=1e-4)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_units_and_noise(m):
    assert_close(m.db_to_linear(3.0), 1.9952623, rtol=1e-6)  # power ratio, not amplitude
    assert_close(m.db_to_linear(23.0), 199.52623, rtol=1e-6)
    assert_close(m.linear_to_db(100.0), 20.0, rtol=1e-6)
    assert_close(m.dbm_to_watt(46.0), 39.810717, rtol=1e-6)  # P_BS = 40 W ~ 46 dBm
    assert_close(m.dbm_to_watt(30.0), 1.0, rtol=1e-6)
    assert_close(m.noise_psd_w_per_hz(9.0), 10.0 ** (-16.5 - 3.0), rtol=1e-5)  # -165 dBm/Hz
    assert_close(m.noise_psd_w_per_hz(7.0), 10.0 ** (-16.7 - 3.0), rtol=1e-5)
    assert_close(m.noise_psd_w_per_hz(0.0, -170.0), 1e-20, rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_air_to_ground_hand_computed(m):
    k0 = (4 * math.pi * 2e9 / 299_792_458.0) ** 2
    # Straight above at 100 m: theta = 90 deg, Liu P_LoS = 0.36 * 90^0.21.
    theta = m.elevation_deg(0.0, 100.0)
    assert_close(theta, 90.0, rtol=1e-5)  # JAX: r >= 1 mm, atan polynomial
    p = m.los_probability_liu(theta)
    assert_close(p, 0.36 * 90.0**0.21, rtol=1e-5)
    mu = float(p) * 10**0.3 + (1 - float(p)) * 10**2.3
    assert_close(m.air_to_ground_gain(100.0, p), 1.0 / (k0 * 100.0**2 * mu), rtol=1e-5)
    # 45 degrees, and the Liu clip at 1 (b1 = 1).
    assert_close(m.elevation_deg(100.0, 100.0), 45.0, rtol=1e-5)
    assert float(m.los_probability_liu(45.0, 1.0, 0.5)) == 1.0
    assert float(m.los_probability_liu(3.0, 0.36, 0.21, 5.0)) == 0.0
    # Al-Hourani at theta = a gives 1 / (1 + a).
    for a, b, _, _ in R.AL_HOURANI_PRESETS.values():
        assert_close(m.los_probability_al_hourani(a, a, b), 1.0 / (1.0 + a), rtol=1e-5)


@given(bandwidth=st.floats(1e5, 1e8), snr=st.floats(0.0, 1e9), users=st.integers(0, 200))
@HYP_SETTINGS
def test_shared_rate_from_log1p_snr_is_shared_rate_bit_for_bit(bandwidth, snr, users):
    """The form the difference rewards' counterfactuals call (``ln(1 + SNR)`` computed once per link)."""
    snr32 = jnp.float32(snr)
    want = np.asarray(C.shared_rate(bandwidth, snr32, users))
    got = np.asarray(shared_rate_from_log1p_snr(bandwidth, jnp.log1p(snr32), users))
    assert got.tobytes() == want.tobytes()


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_bs_rates_hand_computed(m):
    n0 = 10.0 ** (-19.5)
    g = 1e-12
    snr = P_BS * g / (n0 * W_BS)
    assert_close(m.bs_snr(1000.0, P_BS, W_BS, n0), P_BS * 10**-12.81 / (n0 * W_BS), rtol=1e-5)
    assert_close(m.bs_snr(1000.0, P_BS, W_BS, n0, 8.0), P_BS * 10**-13.61 / (n0 * W_BS), rtol=1e-5)
    assert_close(m.shared_rate(W_BS, snr, 4), W_BS / 4 * math.log2(1 + snr), rtol=1e-5)
    assert_close(m.shared_rate(W_BS, snr, 0), W_BS * math.log2(1 + snr), rtol=1e-5)  # K >= 1
    # Eq. (2): K < X uses W/K as the noise bandwidth, K >= X uses W/X.
    k = 10
    assert_close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / k * n0)),
        rtol=1e-5,
    )
    k = 80
    assert_close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / X_SUB * n0)),
        rtol=1e-5,
    )
    k = X_SUB  # boundary: K = X takes the second branch (both coincide here)
    assert_close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / X_SUB * n0)),
        rtol=1e-5,
    )


@pytest.mark.parametrize("los_model", LOS_MODELS)
def test_random_scene_matches_reference(los_model):
    rng = case_rng("scene" + los_model)
    veh = as_f32(rng.uniform(0.0, 2000.0, (200, 2)))
    present = rng.random(200) < 0.8
    uav = as_f32(np.column_stack([rng.uniform(0, 2000, 5), rng.uniform(0, 2000, 5), [50.0, 100, 150, 200, 300]]))
    uav[0, :2] = veh[0]  # exactly above a vehicle
    scene_jax = jax.jit(functools.partial(scene_metrics, C, jnp, los_model=los_model))
    got, mos_j = scene_jax(jnp.asarray(uav), jnp.asarray(veh), jnp.asarray(present))
    want, mos_n = scene_metrics(R, np, uav.astype(np.float64), veh.astype(np.float64), present, los_model)
    assert_close(mos_j, mos_n, rtol=1e-4, atol=1e-5)
    for name in SLOT_FIELDS:
        assert_close(getattr(got, name), want[name], rtol=1e-4, atol=1e-5)
    assert 0 < want["offloading_rate"] < 1
