"""Tests of jaxmec.channel, continued: JAX (float32) against the independent NumPy transcription
``jaxmec.sim.reference.channel_np`` (float64) on seeded random inputs. Shared constants: ``test_channel``."""

from __future__ import annotations

import numpy as np
import pytest
from channel_cases import (
    GAMMA_TH,
    H_BS,
    H_VEH,
    LOS_MODELS,
    NF_BS,
    NF_U,
    P_BS,
    P_U,
    SLOT_FIELDS,
    W_BS,
    W_U,
    X_SUB,
    as_f32,
    as_f64,
    assert_close,
    case_rng,
    los_parameters,
)

from jaxmec import channel as C
from jaxmec.sim.reference import channel_np as R

# ----------------------------------------------------------------------------
# JAX (float32) vs the NumPy reference (float64) on random inputs
# ----------------------------------------------------------------------------
N_RANDOM = 4096


def _geometry(rng, n=N_RANDOM):
    horizontal = rng.uniform(0.0, 2000.0, n)
    horizontal[:16] = 0.0
    height = rng.uniform(1.0, 300.0, n)
    return as_f32(horizontal), as_f32(height)


def test_random_unit_conversions():
    rng = case_rng("units")
    x_db = as_f32(rng.uniform(-200.0, 60.0, N_RANDOM))
    assert_close(C.db_to_linear(x_db), R.db_to_linear(x_db), rtol=2e-5)
    assert_close(C.dbm_to_watt(x_db), R.dbm_to_watt(x_db), rtol=2e-5)
    assert_close(C.noise_psd_w_per_hz(x_db / 20), R.noise_psd_w_per_hz(x_db / 20), rtol=2e-5)
    lin = as_f32(10.0 ** rng.uniform(-30.0, 30.0, N_RANDOM))
    assert_close(C.linear_to_db(lin), R.linear_to_db(lin), rtol=1e-5, atol=1e-5)


def test_random_geometry():
    rng = case_rng("geometry")
    dx = as_f32(rng.uniform(-2000.0, 2000.0, N_RANDOM))
    dy = as_f32(rng.uniform(-2000.0, 2000.0, N_RANDOM))
    dx[:8] = 0.0
    dy[:4] = 0.0
    # The JAX norm is smoothed by 1e-6 m^2 (at most 1 mm of error).
    assert_close(C.horizontal_distance(dx, dy), R.horizontal_distance(dx, dy), rtol=1e-6, atol=1.001e-3)
    horizontal, height = _geometry(rng)
    assert_close(C.distance_3d(horizontal, height), R.distance_3d(horizontal, height), rtol=1e-6)
    # channel.elevation_deg documents an absolute error below 1.2e-4 degrees and floors
    # the horizontal distance at 1 mm (as horizontal_distance's smoothing does).
    elevation = C.elevation_deg(horizontal, height)
    assert_close(elevation, R.elevation_deg(np.maximum(horizontal, 1e-3), height), rtol=1e-5, atol=1.5e-4)
    assert_close(
        elevation[horizontal > 0],
        R.elevation_deg(horizontal, height)[horizontal > 0],
        rtol=1e-5,
        atol=1.5e-4,
    )


@pytest.mark.parametrize("bs_model", ["psd", "paper"])
def test_random_bs_link(bs_model):
    rng = case_rng("bs" + bs_model)
    horizontal = rng.uniform(0.0, 2000.0, N_RANDOM)
    d = as_f32(np.hypot(horizontal, H_BS - H_VEH))
    shadow = as_f32(rng.normal(0.0, 8.0, N_RANDOM))
    k = as_f32(rng.integers(0, 121, N_RANDOM))  # both K < X and K >= X
    n0 = float(R.noise_psd_w_per_hz(NF_BS))
    assert_close(C.bs_path_loss_db(d), R.bs_path_loss_db(d), rtol=1e-6)
    assert_close(C.bs_channel_gain(d), R.bs_channel_gain(d), rtol=1e-4)
    snr_j = C.bs_snr(d, P_BS, W_BS, n0, shadow)
    snr_n = R.bs_snr(d, P_BS, W_BS, n0, shadow)
    assert_close(snr_j, snr_n, rtol=1e-4)
    if bs_model == "psd":
        assert_close(C.shared_rate(W_BS, snr_j, k), R.shared_rate(W_BS, snr_n, k), rtol=1e-4)
    else:
        g = as_f32(R.bs_channel_gain(d) * 10 ** (-shadow / 10))
        assert_close(
            C.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
            R.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
            rtol=1e-4,
        )


@pytest.mark.parametrize("los_model", LOS_MODELS)
def test_random_air_to_ground(los_model):
    rng = case_rng("a2g" + los_model)
    horizontal, height = _geometry(rng)
    theta = as_f32(R.elevation_deg(horizontal, height))
    p_j, mu_l_j, mu_n_j = los_parameters(C, theta, los_model)
    p_n, mu_l_n, mu_n_n = los_parameters(R, theta, los_model)
    assert_close(p_j, p_n, rtol=1e-4, atol=1e-7)
    d = as_f32(R.distance_3d(horizontal, height))
    p = as_f32(p_n)
    g_j = C.air_to_ground_gain(d, p, 2e9, 2.0, mu_l_j, mu_n_j)
    g_n = R.air_to_ground_gain(d, p, 2e9, 2.0, mu_l_n, mu_n_n)
    assert_close(g_j, g_n, rtol=1e-4)
    n0 = float(R.noise_psd_w_per_hz(NF_U))
    g = as_f32(g_n)
    snr_j = C.snr_constant_psd(P_U, g, W_U, n0)
    snr_n = R.snr_constant_psd(P_U, g, W_U, n0)
    assert_close(snr_j, snr_n, rtol=1e-4)
    k = as_f32(rng.integers(0, 30, N_RANDOM))
    assert_close(C.shared_rate(W_U, as_f32(snr_n), k), R.shared_rate(W_U, as_f32(snr_n), k), rtol=1e-4)


def test_random_liu_parameters():
    rng = case_rng("liu-params")
    theta = as_f32(rng.uniform(-10.0, 90.0, N_RANDOM))
    b1 = as_f32(rng.uniform(0.05, 1.0, N_RANDOM))
    b2 = as_f32(rng.uniform(0.05, 1.0, N_RANDOM))
    zeta = as_f32(rng.uniform(0.0, 20.0, N_RANDOM))
    theta[:32] = zeta[:32]  # theta = zeta exactly
    assert_close(
        C.los_probability_liu(theta, b1, b2, zeta),
        R.los_probability_liu(theta, b1, b2, zeta),
        rtol=1e-4,
        atol=1e-6,
    )


def test_random_air_to_ground_parameters():
    rng = case_rng("a2g-params")
    d = as_f32(rng.uniform(1.0, 3000.0, N_RANDOM))
    p = as_f32(rng.uniform(0.0, 1.0, N_RANDOM))
    fc = as_f32(rng.uniform(0.7e9, 6e9, N_RANDOM))
    alpha = as_f32(rng.uniform(2.0, 4.0, N_RANDOM))
    mu_l = as_f32(10 ** rng.uniform(0.0, 0.5, N_RANDOM))
    mu_n = as_f32(10 ** rng.uniform(1.0, 3.5, N_RANDOM))
    assert_close(
        C.air_to_ground_gain(d, p, fc, alpha, mu_l, mu_n),
        R.air_to_ground_gain(d, p, fc, alpha, mu_l, mu_n),
        rtol=2e-4,  # d^alpha with alpha up to 4 amplifies float32 rounding of log d
    )
    assert_close(C.free_space_constant(fc), R.free_space_constant(fc), rtol=1e-5)


def test_random_outage():
    rng = case_rng("outage")
    rate = as_f32(rng.uniform(0.0, 1e9, N_RANDOM))
    snr = as_f32(10 ** rng.uniform(-3.0, 3.0, N_RANDOM))
    snr[:64] = 1.0  # exactly at the threshold: carries
    snr[64:128] = np.nextafter(np.float32(1.0), np.float32(0.0))  # just below: outage
    np.testing.assert_array_equal(as_f64(C.apply_outage(rate, snr, GAMMA_TH)), R.apply_outage(rate, snr, GAMMA_TH))


def _random_rates(rng, n=N_RANDOM):
    rate = np.concatenate([10 ** rng.uniform(0.0, 9.0, n // 2), rng.uniform(0.0, 1e9, n - n // 2)])
    rate[:16] = 0.0
    return as_f32(rate)


def test_random_qoe():
    rng = case_rng("qoe")
    rate = _random_rates(rng)
    served = rate >= 1.0  # the JAX delay floors the rate at 1 bit/s
    assert_close(C.page_load_delay_s(rate[served]), R.page_load_delay_s(rate[served]), rtol=1e-4)
    assert_close(C.mos_from_rate(rate), R.mos_from_rate(rate), rtol=1e-4, atol=1e-6)
    delay = as_f32(10 ** rng.uniform(-2.0, 4.0, N_RANDOM))
    assert_close(C.mos_from_delay(delay), R.mos_from_delay(delay), rtol=1e-5)
    # Non-default web-page parameters.
    rtt = as_f32(rng.uniform(0.01, 0.5, N_RANDOM))
    fs = as_f32(10 ** rng.uniform(5.0, 8.0, N_RANDOM))
    mss = as_f32(rng.uniform(4000.0, 12000.0, N_RANDOM))
    c1 = as_f32(rng.uniform(0.5, 2.0, N_RANDOM))
    c2 = as_f32(rng.uniform(3.0, 6.0, N_RANDOM))
    assert_close(
        C.mos_from_rate(rate, rtt, fs, mss, c1, c2),
        R.mos_from_rate(rate, rtt, fs, mss, c1, c2),
        rtol=1e-4,
        atol=1e-6,
    )


def _random_association_inputs(rng, batch=64, aps=6, vehicles=40):
    # Quantised SNRs create many exact ties; some values sit exactly at the threshold.
    snr = as_f32(rng.choice([0.0, 0.5, 1.0, 2.0, 4.0, 8.0], size=(batch, aps, vehicles)))
    eligible = rng.random((batch, aps, vehicles)) < 0.6
    eligible[:, :, :5] = False  # all-ineligible columns
    eligible[:8] = True
    return snr, eligible


def test_random_association():
    rng = case_rng("assoc")
    snr, eligible = _random_association_inputs(rng)
    got = as_f64(C.associate_max_snr(snr, eligible, GAMMA_TH))
    want = R.associate_max_snr(snr, eligible, GAMMA_TH)
    np.testing.assert_array_equal(got, want)
    # Continuous SNRs (no ties).
    snr = as_f32(10 ** rng.uniform(-2.0, 4.0, snr.shape))
    got = as_f64(C.associate_max_snr(snr, eligible, GAMMA_TH))
    np.testing.assert_array_equal(got, R.associate_max_snr(snr, eligible, GAMMA_TH))


def test_random_slot_metrics():
    rng = case_rng("slot")
    snr, eligible = _random_association_inputs(rng)
    present = rng.random((snr.shape[0], snr.shape[-1])) < 0.7
    present[:4] = False  # nobody present
    assoc = R.associate_max_snr(snr, eligible, GAMMA_TH)
    mos = as_f32(rng.uniform(1.0, 4.5, present.shape))
    got = C.slot_metrics(mos, present, as_f32(assoc))
    want = R.slot_metrics(mos, present, assoc)
    assert set(want) == set(SLOT_FIELDS)
    for name in SLOT_FIELDS:
        assert_close(getattr(got, name), want[name], rtol=1e-5, atol=1e-6)
