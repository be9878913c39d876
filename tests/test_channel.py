"""Tests of jaxmec.channel (MODEL.md sections 3-4).

* MODEL.md check values (MOS, BS path loss, K0, Al-Hourani presets, noise);
* JAX (float32) against the independent NumPy transcription
  ``jaxmec.reference.channel_np`` (float64) on seeded random inputs;
* properties (hypothesis, derandomised): ranges, monotonicity, finiteness;
* differentiability of a small scene's total MOS w.r.t. a UAV position and of
  every function at its edge cases;
* jit / vmap / broadcasting invariance;
* max-SNR association and slot metrics on hand-made cases.
"""

from __future__ import annotations

import functools
import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from jaxmec import channel as C
from jaxmec.reference import channel_np as R

# Deterministic, bounded hypothesis runs (no example database, no deadline:
# the first call of each test pays a jit compile).
_HYP = settings(
    derandomize=True,
    max_examples=60,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)

FUNCTIONS = [
    "db_to_linear",
    "linear_to_db",
    "dbm_to_watt",
    "noise_psd_w_per_hz",
    "horizontal_distance",
    "distance_3d",
    "elevation_deg",
    "bs_path_loss_db",
    "bs_channel_gain",
    "bs_snr",
    "bs_rate_paper",
    "los_probability_liu",
    "los_probability_al_hourani",
    "free_space_constant",
    "air_to_ground_gain",
    "snr_constant_psd",
    "shared_rate",
    "apply_outage",
    "page_load_delay_s",
    "mos_from_delay",
    "mos_from_rate",
    "associate_max_snr",
    "slot_metrics",
]
PRESETS = list(R.AL_HOURANI_PRESETS)
LOS_MODELS = ["liu", *PRESETS]
SLOT_FIELDS = list(C.SlotMetrics._fields)

# Scene constants (MODEL.md 1 and 3 defaults).
H_VEH = 1.5
H_BS = 25.0
P_BS, W_BS, X_SUB, NF_BS = 40.0, 10e6, 50, 9.0
P_U, W_U, NF_U = 1.0, 5e6, 7.0
GAMMA_TH = 1.0  # 0 dB
R_COV = 300.0


def _np(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64)


def _close(got, want, rtol=1e-4, atol=0.0):
    np.testing.assert_allclose(_np(got), _np(want), rtol=rtol, atol=atol)


def _all_finite(tree) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x)))) for x in jax.tree.leaves(tree))


def _metric(metrics, name):
    return metrics[name] if isinstance(metrics, dict) else getattr(metrics, name)


def _los(m, theta_deg, los_model):
    """(P_LoS, mu_LoS, mu_NLoS) of a LoS model through module ``m`` (channel or reference)."""
    if los_model == "liu":
        return m.los_probability_liu(theta_deg), 10.0**0.3, 10.0**2.3
    a, b, eta_los_db, eta_nlos_db = m.AL_HOURANI_PRESETS[los_model]
    p = m.los_probability_al_hourani(theta_deg, a, b)
    return p, m.db_to_linear(eta_los_db), m.db_to_linear(eta_nlos_db)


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
# MODEL.md check values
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
    _close(m.mos_from_delay(math.exp(1.0)), 4.6746 - 1.120, rtol=1e-6)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_page_load_delay_hand_computed(m):
    # At 1 Mb/s: L1 = log2(1e6 * 0.1 / 11680 + 1) - 1, L2 = log2(8e6 / 23360 + 1) - 1, L = L1.
    r, rtt, fs, mss = 1e6, 0.1, 8e6, 11680.0
    l1 = math.log2(r * rtt / mss + 1) - 1
    l2 = math.log2(fs / (2 * mss) + 1) - 1
    assert 0 < l1 < l2
    want = 3 * rtt + fs / r + l1 * (mss / r + rtt) - 2 * mss * (2**l1 - 1) / r
    _close(m.page_load_delay_s(r), want, rtol=1e-5)
    # Far above the slow-start limit L = L2 and FS/r cancels the last term exactly.
    r = 1e12
    _close(m.page_load_delay_s(r), 3 * rtt + l2 * (mss / r + rtt), rtol=1e-4)
    # Below MSS/RTT there is no slow-start round: d = 3 RTT + FS / r.
    r = 1e5
    _close(m.page_load_delay_s(r), 3 * rtt + fs / r, rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_bs_path_loss_check_values(m):
    _close(m.bs_path_loss_db(1000.0), 128.1, rtol=1e-6)
    _close(m.bs_path_loss_db(2000.0), 128.1 + 37.6 * math.log10(2.0), rtol=1e-6)
    _close(m.bs_path_loss_db(100.0), 128.1 - 37.6, rtol=1e-6)
    _close(m.bs_channel_gain(1000.0), 10.0**-12.81, rtol=1e-5)
    _close(m.bs_channel_gain(100.0), 10.0 ** (-(128.1 - 37.6) / 10), rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_free_space_constant_at_2ghz(m):
    k0 = (4 * math.pi * 2e9 / 299_792_458.0) ** 2
    _close(m.free_space_constant(2e9), k0, rtol=1e-6)
    assert abs(k0 - 7028.2) < 0.1
    # Free-space loss at 1 m, 2 GHz: 38.47 dB.
    _close(m.linear_to_db(m.free_space_constant(2e9)), 38.468, rtol=1e-4)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_units_and_noise(m):
    _close(m.db_to_linear(3.0), 1.9952623, rtol=1e-6)  # power ratio, not amplitude
    _close(m.db_to_linear(23.0), 199.52623, rtol=1e-6)
    _close(m.linear_to_db(100.0), 20.0, rtol=1e-6)
    _close(m.dbm_to_watt(46.0), 39.810717, rtol=1e-6)  # P_BS = 40 W ~ 46 dBm
    _close(m.dbm_to_watt(30.0), 1.0, rtol=1e-6)
    _close(m.noise_psd_w_per_hz(9.0), 10.0 ** (-16.5 - 3.0), rtol=1e-5)  # -165 dBm/Hz
    _close(m.noise_psd_w_per_hz(7.0), 10.0 ** (-16.7 - 3.0), rtol=1e-5)
    _close(m.noise_psd_w_per_hz(0.0, -170.0), 1e-20, rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_air_to_ground_hand_computed(m):
    k0 = (4 * math.pi * 2e9 / 299_792_458.0) ** 2
    # Straight above at 100 m: theta = 90 deg, Liu P_LoS = 0.36 * 90^0.21.
    theta = m.elevation_deg(0.0, 100.0)
    _close(theta, 90.0, rtol=1e-5)  # JAX: r >= 1 mm, atan polynomial
    p = m.los_probability_liu(theta)
    _close(p, 0.36 * 90.0**0.21, rtol=1e-5)
    mu = float(p) * 10**0.3 + (1 - float(p)) * 10**2.3
    _close(m.air_to_ground_gain(100.0, p), 1.0 / (k0 * 100.0**2 * mu), rtol=1e-5)
    # 45 degrees, and the Liu clip at 1 (b1 = 1).
    _close(m.elevation_deg(100.0, 100.0), 45.0, rtol=1e-5)
    assert float(m.los_probability_liu(45.0, 1.0, 0.5)) == 1.0
    assert float(m.los_probability_liu(3.0, 0.36, 0.21, 5.0)) == 0.0
    # Al-Hourani at theta = a gives 1 / (1 + a).
    for a, b, _, _ in R.AL_HOURANI_PRESETS.values():
        _close(m.los_probability_al_hourani(a, a, b), 1.0 / (1.0 + a), rtol=1e-5)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_bs_rates_hand_computed(m):
    n0 = 10.0 ** (-19.5)
    g = 1e-12
    snr = P_BS * g / (n0 * W_BS)
    _close(m.bs_snr(1000.0, P_BS, W_BS, n0), P_BS * 10**-12.81 / (n0 * W_BS), rtol=1e-5)
    _close(m.bs_snr(1000.0, P_BS, W_BS, n0, 8.0), P_BS * 10**-13.61 / (n0 * W_BS), rtol=1e-5)
    _close(m.shared_rate(W_BS, snr, 4), W_BS / 4 * math.log2(1 + snr), rtol=1e-5)
    _close(m.shared_rate(W_BS, snr, 0), W_BS * math.log2(1 + snr), rtol=1e-5)  # K >= 1
    # Eq. (2): K < X uses W/K as the noise bandwidth, K >= X uses W/X.
    k = 10
    _close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / k * n0)),
        rtol=1e-5,
    )
    k = 80
    _close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / X_SUB * n0)),
        rtol=1e-5,
    )
    k = X_SUB  # boundary: K = X takes the second branch (both coincide here)
    _close(
        m.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
        W_BS / k * math.log2(1 + P_BS * g / (W_BS / X_SUB * n0)),
        rtol=1e-5,
    )


# ----------------------------------------------------------------------------
# JAX (float32) vs the NumPy reference (float64) on random inputs
# ----------------------------------------------------------------------------
N_RANDOM = 4096


def _rng(tag: str) -> np.random.Generator:
    return np.random.default_rng([20240611, *map(ord, tag)])


def _f32(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float32)


def _geometry(rng, n=N_RANDOM):
    horizontal = rng.uniform(0.0, 2000.0, n)
    horizontal[:16] = 0.0
    height = rng.uniform(1.0, 300.0, n)
    return _f32(horizontal), _f32(height)


def test_random_unit_conversions():
    rng = _rng("units")
    x_db = _f32(rng.uniform(-200.0, 60.0, N_RANDOM))
    _close(C.db_to_linear(x_db), R.db_to_linear(x_db), rtol=2e-5)
    _close(C.dbm_to_watt(x_db), R.dbm_to_watt(x_db), rtol=2e-5)
    _close(C.noise_psd_w_per_hz(x_db / 20), R.noise_psd_w_per_hz(x_db / 20), rtol=2e-5)
    lin = _f32(10.0 ** rng.uniform(-30.0, 30.0, N_RANDOM))
    _close(C.linear_to_db(lin), R.linear_to_db(lin), rtol=1e-5, atol=1e-5)


def test_random_geometry():
    rng = _rng("geometry")
    dx = _f32(rng.uniform(-2000.0, 2000.0, N_RANDOM))
    dy = _f32(rng.uniform(-2000.0, 2000.0, N_RANDOM))
    dx[:8] = 0.0
    dy[:4] = 0.0
    # The JAX norm is smoothed by 1e-6 m^2 (at most 1 mm of error).
    _close(C.horizontal_distance(dx, dy), R.horizontal_distance(dx, dy), rtol=1e-6, atol=1.001e-3)
    horizontal, height = _geometry(rng)
    _close(C.distance_3d(horizontal, height), R.distance_3d(horizontal, height), rtol=1e-6)
    # channel.elevation_deg documents an absolute error below 1.2e-4 degrees and floors
    # the horizontal distance at 1 mm (as horizontal_distance's smoothing does).
    elevation = C.elevation_deg(horizontal, height)
    _close(elevation, R.elevation_deg(np.maximum(horizontal, 1e-3), height), rtol=1e-5, atol=1.5e-4)
    _close(
        elevation[horizontal > 0],
        R.elevation_deg(horizontal, height)[horizontal > 0],
        rtol=1e-5,
        atol=1.5e-4,
    )


@pytest.mark.parametrize("bs_model", ["psd", "paper"])
def test_random_bs_link(bs_model):
    rng = _rng("bs" + bs_model)
    horizontal = rng.uniform(0.0, 2000.0, N_RANDOM)
    d = _f32(np.hypot(horizontal, H_BS - H_VEH))
    shadow = _f32(rng.normal(0.0, 8.0, N_RANDOM))
    k = _f32(rng.integers(0, 121, N_RANDOM))  # both K < X and K >= X
    n0 = float(R.noise_psd_w_per_hz(NF_BS))
    _close(C.bs_path_loss_db(d), R.bs_path_loss_db(d), rtol=1e-6)
    _close(C.bs_channel_gain(d), R.bs_channel_gain(d), rtol=1e-4)
    snr_j = C.bs_snr(d, P_BS, W_BS, n0, shadow)
    snr_n = R.bs_snr(d, P_BS, W_BS, n0, shadow)
    _close(snr_j, snr_n, rtol=1e-4)
    if bs_model == "psd":
        _close(C.shared_rate(W_BS, snr_j, k), R.shared_rate(W_BS, snr_n, k), rtol=1e-4)
    else:
        g = _f32(R.bs_channel_gain(d) * 10 ** (-shadow / 10))
        _close(
            C.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
            R.bs_rate_paper(g, P_BS, W_BS, n0, k, X_SUB),
            rtol=1e-4,
        )


@pytest.mark.parametrize("los_model", LOS_MODELS)
def test_random_air_to_ground(los_model):
    rng = _rng("a2g" + los_model)
    horizontal, height = _geometry(rng)
    theta = _f32(R.elevation_deg(horizontal, height))
    p_j, mu_l_j, mu_n_j = _los(C, theta, los_model)
    p_n, mu_l_n, mu_n_n = _los(R, theta, los_model)
    _close(p_j, p_n, rtol=1e-4, atol=1e-7)
    d = _f32(R.distance_3d(horizontal, height))
    p = _f32(p_n)
    g_j = C.air_to_ground_gain(d, p, 2e9, 2.0, mu_l_j, mu_n_j)
    g_n = R.air_to_ground_gain(d, p, 2e9, 2.0, mu_l_n, mu_n_n)
    _close(g_j, g_n, rtol=1e-4)
    n0 = float(R.noise_psd_w_per_hz(NF_U))
    g = _f32(g_n)
    snr_j = C.snr_constant_psd(P_U, g, W_U, n0)
    snr_n = R.snr_constant_psd(P_U, g, W_U, n0)
    _close(snr_j, snr_n, rtol=1e-4)
    k = _f32(rng.integers(0, 30, N_RANDOM))
    _close(C.shared_rate(W_U, _f32(snr_n), k), R.shared_rate(W_U, _f32(snr_n), k), rtol=1e-4)


def test_random_liu_parameters():
    rng = _rng("liu-params")
    theta = _f32(rng.uniform(-10.0, 90.0, N_RANDOM))
    b1 = _f32(rng.uniform(0.05, 1.0, N_RANDOM))
    b2 = _f32(rng.uniform(0.05, 1.0, N_RANDOM))
    zeta = _f32(rng.uniform(0.0, 20.0, N_RANDOM))
    theta[:32] = zeta[:32]  # theta = zeta exactly
    _close(
        C.los_probability_liu(theta, b1, b2, zeta),
        R.los_probability_liu(theta, b1, b2, zeta),
        rtol=1e-4,
        atol=1e-6,
    )


def test_random_air_to_ground_parameters():
    rng = _rng("a2g-params")
    d = _f32(rng.uniform(1.0, 3000.0, N_RANDOM))
    p = _f32(rng.uniform(0.0, 1.0, N_RANDOM))
    fc = _f32(rng.uniform(0.7e9, 6e9, N_RANDOM))
    alpha = _f32(rng.uniform(2.0, 4.0, N_RANDOM))
    mu_l = _f32(10 ** rng.uniform(0.0, 0.5, N_RANDOM))
    mu_n = _f32(10 ** rng.uniform(1.0, 3.5, N_RANDOM))
    _close(
        C.air_to_ground_gain(d, p, fc, alpha, mu_l, mu_n),
        R.air_to_ground_gain(d, p, fc, alpha, mu_l, mu_n),
        rtol=2e-4,  # d^alpha with alpha up to 4 amplifies float32 rounding of log d
    )
    _close(C.free_space_constant(fc), R.free_space_constant(fc), rtol=1e-5)


def test_random_outage():
    rng = _rng("outage")
    rate = _f32(rng.uniform(0.0, 1e9, N_RANDOM))
    snr = _f32(10 ** rng.uniform(-3.0, 3.0, N_RANDOM))
    snr[:64] = 1.0  # exactly at the threshold: carries
    snr[64:128] = np.nextafter(np.float32(1.0), np.float32(0.0))  # just below: outage
    np.testing.assert_array_equal(
        _np(C.apply_outage(rate, snr, GAMMA_TH)), R.apply_outage(rate, snr, GAMMA_TH)
    )


def _random_rates(rng, n=N_RANDOM):
    rate = np.concatenate([10 ** rng.uniform(0.0, 9.0, n // 2), rng.uniform(0.0, 1e9, n - n // 2)])
    rate[:16] = 0.0
    return _f32(rate)


def test_random_qoe():
    rng = _rng("qoe")
    rate = _random_rates(rng)
    served = rate >= 1.0  # the JAX delay floors the rate at 1 bit/s
    _close(C.page_load_delay_s(rate[served]), R.page_load_delay_s(rate[served]), rtol=1e-4)
    _close(C.mos_from_rate(rate), R.mos_from_rate(rate), rtol=1e-4, atol=1e-6)
    delay = _f32(10 ** rng.uniform(-2.0, 4.0, N_RANDOM))
    _close(C.mos_from_delay(delay), R.mos_from_delay(delay), rtol=1e-5)
    # Non-default web-page parameters.
    rtt = _f32(rng.uniform(0.01, 0.5, N_RANDOM))
    fs = _f32(10 ** rng.uniform(5.0, 8.0, N_RANDOM))
    mss = _f32(rng.uniform(4000.0, 12000.0, N_RANDOM))
    c1 = _f32(rng.uniform(0.5, 2.0, N_RANDOM))
    c2 = _f32(rng.uniform(3.0, 6.0, N_RANDOM))
    _close(
        C.mos_from_rate(rate, rtt, fs, mss, c1, c2),
        R.mos_from_rate(rate, rtt, fs, mss, c1, c2),
        rtol=1e-4,
        atol=1e-6,
    )


def _random_association_inputs(rng, batch=64, aps=6, vehicles=40):
    # Quantised SNRs create many exact ties; some values sit exactly at the threshold.
    snr = _f32(rng.choice([0.0, 0.5, 1.0, 2.0, 4.0, 8.0], size=(batch, aps, vehicles)))
    eligible = rng.random((batch, aps, vehicles)) < 0.6
    eligible[:, :, :5] = False  # all-ineligible columns
    eligible[:8] = True
    return snr, eligible


def test_random_association():
    rng = _rng("assoc")
    snr, eligible = _random_association_inputs(rng)
    got = _np(C.associate_max_snr(snr, eligible, GAMMA_TH))
    want = R.associate_max_snr(snr, eligible, GAMMA_TH)
    np.testing.assert_array_equal(got, want)
    # Continuous SNRs (no ties).
    snr = _f32(10 ** rng.uniform(-2.0, 4.0, snr.shape))
    got = _np(C.associate_max_snr(snr, eligible, GAMMA_TH))
    np.testing.assert_array_equal(got, R.associate_max_snr(snr, eligible, GAMMA_TH))


def test_random_slot_metrics():
    rng = _rng("slot")
    snr, eligible = _random_association_inputs(rng)
    present = rng.random((snr.shape[0], snr.shape[-1])) < 0.7
    present[:4] = False  # nobody present
    assoc = R.associate_max_snr(snr, eligible, GAMMA_TH)
    mos = _f32(rng.uniform(1.0, 4.5, present.shape))
    got = C.slot_metrics(mos, present, _f32(assoc))
    want = R.slot_metrics(mos, present, assoc)
    assert set(want) == set(SLOT_FIELDS)
    for name in SLOT_FIELDS:
        _close(getattr(got, name), want[name], rtol=1e-5, atol=1e-6)


# ----------------------------------------------------------------------------
# A small scene through the whole chain (both implementations)
# ----------------------------------------------------------------------------
BS_XY = (1000.0, 1000.0)


def scene_metrics(m, xp, uav_xyh, veh_xy, present, los_model="liu", p_uav=P_U, snr_th=GAMMA_TH):
    """One BS (AP 0) plus UAVs (APs 1..N) serving M vehicles, via module ``m``.

    ``uav_xyh`` is ``[N, 3]``, ``veh_xy`` is ``[M, 2]``, ``present`` ``[M]``.
    Returns (metrics, per-vehicle MOS).
    """
    # UAV -> vehicle, [N, M].
    horizontal = m.horizontal_distance(
        uav_xyh[:, None, 0] - veh_xy[None, :, 0], uav_xyh[:, None, 1] - veh_xy[None, :, 1]
    )
    height = uav_xyh[:, None, 2] - H_VEH
    d = m.distance_3d(horizontal, height)
    theta = m.elevation_deg(horizontal, height)
    p_los, mu_los, mu_nlos = _los(m, theta, los_model)
    gain_u = m.air_to_ground_gain(d, p_los, 2e9, 2.0, mu_los, mu_nlos)
    snr_u = m.snr_constant_psd(p_uav, gain_u, W_U, m.noise_psd_w_per_hz(NF_U))
    # BS -> vehicle, [1, M].
    horizontal_bs = m.horizontal_distance(veh_xy[:, 0] - BS_XY[0], veh_xy[:, 1] - BS_XY[1])
    d_bs = m.distance_3d(horizontal_bs, H_BS - H_VEH)
    snr_bs = m.bs_snr(d_bs, P_BS, W_BS, m.noise_psd_w_per_hz(NF_BS))[None, :]
    snr = xp.concatenate([snr_bs, snr_u], axis=0)  # [1 + N, M]
    eligible = xp.concatenate([present[None, :], present[None, :] & (horizontal <= R_COV)], 0)
    assoc = m.associate_max_snr(snr, eligible, snr_th)
    users = assoc.sum(-1, keepdims=True)
    bandwidth = xp.asarray([W_BS] + [W_U] * uav_xyh.shape[0])[:, None]
    rate_ap = m.apply_outage(m.shared_rate(bandwidth, snr, users), snr, snr_th)
    rate = (assoc * rate_ap).sum(0)
    mos = m.mos_from_rate(rate)
    return m.slot_metrics(mos, present, assoc), mos


def _scene_vehicles():
    veh = np.array(
        [
            [700.0, 600.0],  # exactly under the UAV (default UAV below)
            [720.0, 650.0],
            [900.0, 500.0],
            [1000.0, 1000.0],  # at the BS foot
            [1100.0, 1020.0],
            [4800.0, 4800.0],  # far from everything: outage, rate 0
            [650.0, 590.0],
            [10.0, 10.0],
        ],
        dtype=np.float32,
    )
    present = np.array([True, True, True, True, True, True, True, False])
    return veh, present


@pytest.mark.parametrize("los_model", LOS_MODELS)
def test_random_scene_matches_reference(los_model):
    rng = _rng("scene" + los_model)
    veh = _f32(rng.uniform(0.0, 2000.0, (200, 2)))
    present = rng.random(200) < 0.8
    uav = _f32(
        np.column_stack(
            [rng.uniform(0, 2000, 5), rng.uniform(0, 2000, 5), [50.0, 100, 150, 200, 300]]
        )
    )
    uav[0, :2] = veh[0]  # exactly above a vehicle
    scene_jax = jax.jit(functools.partial(scene_metrics, C, jnp, los_model=los_model))
    got, mos_j = scene_jax(jnp.asarray(uav), jnp.asarray(veh), jnp.asarray(present))
    want, mos_n = scene_metrics(
        R, np, uav.astype(np.float64), veh.astype(np.float64), present, los_model
    )
    _close(mos_j, mos_n, rtol=1e-4, atol=1e-5)
    for name in SLOT_FIELDS:
        _close(getattr(got, name), want[name], rtol=1e-4, atol=1e-5)
    assert 0 < want["offloading_rate"] < 1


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


@_HYP
@given(los_model=st.sampled_from(LOS_MODELS), t1=angles, t2=angles)
def test_p_los_in_unit_interval_and_monotone(los_model, t1, t2):
    lo, hi = sorted((t1, t2))
    p_lo, p_hi = _p_los(lo, los_model), _p_los(hi, los_model)
    assert 0.0 <= p_lo <= 1.0
    assert 0.0 <= p_hi <= 1.0
    assert p_hi >= p_lo


@_HYP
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


@_HYP
@given(
    los_model=st.sampled_from(LOS_MODELS), theta=st.floats(0.0, 90.0), d1=distances, d2=distances
)
def test_air_to_ground_gain_decreasing_in_distance(los_model, theta, d1, d2):
    lo, hi = sorted((d1, d2))
    p_los, mu_los, mu_nlos = _los(C, theta, los_model)
    g_lo = float(_a2g(lo, p_los, 2e9, 2.0, mu_los, mu_nlos))
    g_hi = float(_a2g(hi, p_los, 2e9, 2.0, mu_los, mu_nlos))
    assert 0.0 < g_hi <= g_lo
    if hi > lo * (1 + 1e-4):
        assert g_hi < g_lo


@_HYP
@given(d1=distances, d2=distances)
def test_bs_gain_decreasing_in_distance(d1, d2):
    lo, hi = sorted((d1, d2))
    g_lo, g_hi = float(_bs_gain(lo)), float(_bs_gain(hi))
    assert 0.0 < g_hi <= g_lo
    if hi > lo * (1 + 1e-4):
        assert g_hi < g_lo


@_HYP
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
        assert _all_finite(value), name
    assert float(C.mos_from_rate(np.inf)) == 4.5


@_HYP
@given(
    dx=st.one_of(st.just(0.0), st.floats(-2000.0, 2000.0)),
    dy=st.one_of(st.just(0.0), st.floats(-2000.0, 2000.0)),
    h=st.floats(0.0, 300.0),
    los_model=st.sampled_from(LOS_MODELS),
)
def test_air_to_ground_chain_finite(dx, dy, h, los_model):
    horizontal = C.horizontal_distance(dx, dy)
    theta = C.elevation_deg(horizontal, h)
    p, mu_l, mu_n = _los(C, theta, los_model)
    g = _a2g(C.distance_3d(horizontal, h), p, 2e9, 2.0, mu_l, mu_n)
    snr = C.snr_constant_psd(P_U, g, W_U, C.noise_psd_w_per_hz(NF_U))
    mos = C.mos_from_rate(C.shared_rate(W_U, snr, 1))
    assert _all_finite([horizontal, theta, p, g, snr, mos])
    assert 0.0 <= float(theta) <= 90.0
    assert 1.0 <= float(mos) <= 4.5


# ----------------------------------------------------------------------------
# Differentiability
# ----------------------------------------------------------------------------
@functools.cache
def _scene_value_and_grad(los_model):
    veh, present = _scene_vehicles()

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
    assert _all_finite(grad)


def test_grad_total_mos_is_informative():
    # A UAV near (not above) a served cluster: moving it changes the total MOS.
    value, grad = _scene_grad("liu", P_U, GAMMA_TH)(jnp.asarray([760.0, 640.0, 100.0]))
    assert np.isfinite(float(value)) and _all_finite(grad)
    assert float(jnp.abs(grad).sum()) > 0.0


@pytest.mark.parametrize("p_uav", [1e-13, 1e-9])
def test_grad_total_mos_finite_when_rates_vanish(p_uav):
    # Threshold 0 (linear): every link is a candidate and UAV rates go to 0.
    for uav in [(700.0, 600.0, 100.0), (720.0, 650.0, 300.0)]:
        value, grad = _scene_grad("liu", p_uav, 0.0)(jnp.asarray(uav, jnp.float32))
        assert np.isfinite(float(value))
        assert _all_finite(grad)


@_HYP
@given(
    xy=st.one_of(
        st.sampled_from([tuple(v) for v in _scene_vehicles()[0].tolist()]),
        st.tuples(st.floats(0.0, 2000.0), st.floats(0.0, 2000.0)),
    ),
    h=st.sampled_from([50.0, 100.0, 150.0, 200.0]) | st.floats(1.5, 300.0),
    los_model=st.sampled_from(LOS_MODELS),
)
def test_grad_total_mos_finite_everywhere(xy, h, los_model):
    value, grad = _scene_grad(los_model, P_U, GAMMA_TH)(jnp.asarray([xy[0], xy[1], h], jnp.float32))
    assert np.isfinite(float(value))
    assert _all_finite(grad)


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
    assert _all_finite(grads), grads


@pytest.mark.xfail(
    reason="channel.distance_3d has a NaN gradient at horizontal = height = 0 (sqrt at 0); "
    "unreachable through horizontal_distance's smoothing; reported to the lead",
)
def test_grad_distance_3d_finite_at_zero_distance():
    grads = jax.grad(C.distance_3d, argnums=(0, 1))(jnp.float32(0.0), jnp.float32(0.0))
    assert _all_finite(grads)


def test_grad_through_scene_geometry_above_vehicle():
    # d(horizontal)/d(x) at dx = dy = 0 is finite (smoothed norm), and so is the chain.
    def gain(x):
        horizontal = C.horizontal_distance(x, 0.0)
        theta = C.elevation_deg(horizontal, 98.5)
        return C.air_to_ground_gain(C.distance_3d(horizontal, 98.5), C.los_probability_liu(theta))

    g = jax.grad(gain)(jnp.float32(0.0))
    assert np.isfinite(float(g))


# ----------------------------------------------------------------------------
# jit / vmap / broadcasting
# ----------------------------------------------------------------------------
def _u(rng, shape, lo, hi):
    return _f32(rng.uniform(lo, hi, shape))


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
        _f32(g.integers(0, 100, s)),
        _f32(g.integers(10, 60, s)),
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
        _f32(g.integers(0, 20, s)),
    ),
    "apply_outage": lambda g, s: (
        _u(g, s, 0, 1e8),
        _f32(g.choice([0.5, 1.0, 2.0], s)),
        _f32(g.choice([1.0, 2.0], s)),
    ),
    "page_load_delay_s": lambda g, s: (
        _f32(10 ** g.uniform(0, 9, s)),
        _u(g, s, 0.05, 0.2),
        _u(g, s, 1e6, 1e7),
        _u(g, s, 8000, 12000),
    ),
    "mos_from_delay": lambda g, s: (_u(g, s, 0.01, 100), _u(g, s, 1, 1.2), _u(g, s, 4, 5)),
    "mos_from_rate": lambda g, s: (
        _f32(10 ** g.uniform(0, 9, s)),
        _u(g, s, 0.05, 0.2),
        _u(g, s, 1e6, 1e7),
        _u(g, s, 8000, 12000),
        _u(g, s, 1, 1.2),
        _u(g, s, 4, 5),
    ),
    "associate_max_snr": lambda g, s: (
        _f32(g.choice([0.5, 1.0, 2.0, 4.0], (*s, 4, 7))),
        g.random((*s, 4, 7)) < 0.7,
        _f32(g.choice([0.0, 1.0], (*s, 1, 1))),
    ),
    "slot_metrics": lambda g, s: (
        _u(g, (*s, 7), 1, 4.5),
        g.random((*s, 7)) < 0.7,
        _f32(
            np.eye(4, 7)[g.integers(0, 4, (*s, 7))].swapaxes(-1, -2) * (g.random((*s, 1, 7)) < 0.8)
        ),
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
    args = ARG_BUILDERS[name](_rng("jit" + name), (2, 3))  # two leading batch axes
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
    got = jax.tree.map(
        lambda g, w: np.broadcast_to(np.asarray(g), np.shape(w)), out["broadcast"], want
    )
    _assert_tree_close(got, want)
    _assert_tree_close(out["single"], jax.tree.map(lambda x: x[1, 2], eager))


# ----------------------------------------------------------------------------
# Association and slot metrics (hand-made)
# ----------------------------------------------------------------------------
_associate = jax.jit(C.associate_max_snr)


def _brute_force_association(snr, eligible, threshold):
    aps, vehicles = snr.shape
    out = np.zeros((aps, vehicles))
    for m in range(vehicles):
        best, best_snr = None, None
        for a in range(aps):
            if eligible[a, m] and snr[a, m] >= threshold and (best is None or snr[a, m] > best_snr):
                best, best_snr = a, snr[a, m]
        if best is not None:
            out[best, m] = 1.0
    return out


@_HYP
@given(
    data=st.data(),
    aps=st.integers(1, 5),
    vehicles=st.integers(1, 6),
    threshold=st.sampled_from([0.0, 1.0, 2.0]),
)
def test_association_properties(data, aps, vehicles, threshold):
    snr = np.array(
        data.draw(
            st.lists(
                st.sampled_from([0.0, 0.5, 1.0, 2.0, 3.0]),
                min_size=aps * vehicles,
                max_size=aps * vehicles,
            )
        ),
        dtype=np.float32,
    ).reshape(aps, vehicles)
    eligible = np.array(
        data.draw(st.lists(st.booleans(), min_size=aps * vehicles, max_size=aps * vehicles))
    ).reshape(aps, vehicles)
    # Pad to a fixed [5, 6] shape (padding is ineligible) so that one compile serves all.
    snr_pad = np.zeros((5, 6), np.float32)
    snr_pad[:aps, :vehicles] = snr
    eligible_pad = np.zeros((5, 6), bool)
    eligible_pad[:aps, :vehicles] = eligible
    got_pad = np.asarray(_associate(snr_pad, eligible_pad, np.float32(threshold)))
    assert got_pad.dtype == np.float32
    assert np.all(got_pad[aps:] == 0.0) and np.all(got_pad[:, vehicles:] == 0.0)
    got = got_pad[:aps, :vehicles]
    np.testing.assert_array_equal(got, _brute_force_association(snr, eligible, threshold))
    candidate = eligible & (snr >= threshold)
    np.testing.assert_array_equal(got.sum(0), candidate.any(0).astype(np.float32))
    assert np.all(got[~candidate] == 0.0)


def test_association_hand_made():
    # APs: BS, UAV1, UAV2; vehicles: 6 columns.
    snr = np.array(
        [
            [5.0, 2.0, 3.0, 0.5, 9.0, 4.0],
            [1.0, 2.0, 3.0, 0.8, 9.0, 4.0],
            [7.0, 2.0, 1.0, 0.9, 9.0, 4.0],
        ],
        dtype=np.float32,
    )
    eligible = np.array(
        [
            [True, True, False, True, False, True],
            [True, True, True, True, False, True],
            [True, True, True, True, False, False],
        ]
    )
    want = np.array(
        [
            # col 0: UAV2 strongest; col 1: three-way tie -> BS; col 2: tie UAV1/UAV2 with
            # the BS ineligible -> UAV1; col 3: all below 0 dB; col 4: none eligible;
            # col 5: tie BS/UAV1 (UAV2 ineligible) -> BS.
            [0, 1, 0, 0, 0, 1],
            [0, 0, 1, 0, 0, 0],
            [1, 0, 0, 0, 0, 0],
        ],
        dtype=np.float32,
    )
    for m in (C, R):
        np.testing.assert_array_equal(np.asarray(m.associate_max_snr(snr, eligible, 1.0)), want)


def test_slot_metrics_hand_made():
    # 5 vehicle slots, slot 4 absent (its association and MOS must not count).
    mos = np.array([4.0, 2.0, 1.0, 3.0, 4.5], dtype=np.float32)
    present = np.array([True, True, True, True, False])
    assoc = np.array(
        [
            [1, 0, 0, 0, 0],  # BS serves vehicle 0
            [0, 1, 0, 1, 0],  # UAV1 serves vehicles 1 and 3
            [0, 0, 0, 0, 1],  # UAV2 serves only the absent vehicle 4
        ],
        dtype=np.float32,
    )
    want = {
        "mean_mos": 10.0 / 4,
        "total_mos": 10.0,
        "offloading_rate": 2.0 / 4,
        "uavs_offloading": 1.0,
        "outage_share": 1.0 / 4,  # vehicle 2
    }
    got_jax = C.slot_metrics(mos, present, assoc)
    got_np = R.slot_metrics(mos, present, assoc)
    for name, value in want.items():
        _close(getattr(got_jax, name), value, rtol=1e-6)
        _close(got_np[name], value, rtol=1e-12)
    # Nobody present: mean MOS 1, everything else 0.
    empty = C.slot_metrics(mos, np.zeros(5, bool), assoc)
    assert float(empty.mean_mos) == 1.0
    for name in ("total_mos", "offloading_rate", "uavs_offloading", "outage_share"):
        assert float(getattr(empty, name)) == 0.0
        assert float(R.slot_metrics(mos, np.zeros(5, bool), assoc)[name]) == 0.0
