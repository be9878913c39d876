"""Every UAV -> vehicle channel model checked against its source (docs/model.md).

* Al-Hourani et al. (IEEE WCL 2014): the dB-averaged mean path loss at hand-computed points and the
  paper's four optimal elevation angles (20.34 / 42.44 / 54.62 / 75.52 degrees);
* 3GPP TR 36.777 Annex B (UMa-AV / UMi-AV / RMa-AV): LoS probability (Table B-1) and LoS / NLoS
  path loss (Table B-2) at hand-computed points, the arithmetic written out;
* Liu et al. (IEEE TVT 2019) / the paper's Eq. (4)-(5): unchanged (b1 = 0.36, b2 = 0.21);
* JAX (float32) against the NumPy reference and ConfigError at the configuration boundary;
  hypothesis properties and finite gradients at the validity edges: ``test_channel_sources_properties.py``.
"""

from __future__ import annotations

import inspect
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from channel_cases import as_f32, assert_close, case_rng

from jaxmec import channel as C
from jaxmec.errors import ConfigError
from jaxmec.sim.config import LOS_MODELS, EnvConfig
from jaxmec.sim.params import PhysicalParams, make_params
from jaxmec.sim.reference import channel_np as R
from jaxmec.traces.synthetic import make_synthetic_trace

PRESETS = list(C.AL_HOURANI_PRESETS)
SCENARIOS = list(C.TR36777_SCENARIOS)
#: Al-Hourani et al. 2014, the optimal elevation angles of its table (degrees).
PUBLISHED_OPTIMAL_DEG = {"suburban": 20.34, "urban": 42.44, "dense-urban": 54.62, "high-rise": 75.52}
NEW_FUNCTIONS = [
    "al_hourani_path_loss_db",
    "al_hourani_gain",
    "tr36777_los_probability",
    "tr36777_los_path_loss_db",
    "tr36777_nlos_path_loss_db",
    "tr36777_gain",
]
H_VEH = 1.5


@pytest.mark.parametrize("name", NEW_FUNCTIONS)
def test_reference_has_same_signature(name):
    sig_jax, sig_np = inspect.signature(getattr(C, name)), inspect.signature(getattr(R, name))
    assert list(sig_jax.parameters) == list(sig_np.parameters)
    for p_jax, p_np in zip(sig_jax.parameters.values(), sig_np.parameters.values(), strict=True):
        assert p_jax.default == p_np.default, p_jax.name


def test_los_models_listed():
    assert LOS_MODELS == ("liu", "al-hourani", "3gpp-uma", "3gpp-umi", "3gpp-rma")
    assert tuple(f"3gpp-{s}" for s in SCENARIOS) == LOS_MODELS[2:]
    assert R.TR36777_HEIGHT_RANGE_M == C.TR36777_HEIGHT_RANGE_M


# ----------------------------------------------------------------------------
# Al-Hourani et al. 2014
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("preset", PRESETS)
def test_al_hourani_optimal_elevation_matches_paper(preset):
    got = float(C.al_hourani_optimal_elevation_deg(*C.AL_HOURANI_PRESETS[preset]))
    assert abs(got - PUBLISHED_OPTIMAL_DEG[preset]) < 0.05, got
    # The same optimum by brute force (float64) on R(theta) itself, for two PL_max and two carriers:
    # R = cos(theta) 10^((PL_max - FSPL_1m - excess(theta)) / 20); the optimum depends on the
    # environment only (see jaxmec.sim.channel.al_hourani).
    a, b, eta_los, eta_nlos = C.AL_HOURANI_PRESETS[preset]
    theta = np.arange(0.001, 90.0, 0.001)
    p = R.los_probability_al_hourani(theta, a, b)
    for pl_max, carrier in ((100.0, 2e9), (120.0, 5.8e9)):
        fspl_1m = 20 * np.log10(4 * np.pi * carrier / R.SPEED_OF_LIGHT_M_S)
        radius = np.cos(np.radians(theta)) * 10 ** ((pl_max - fspl_1m - p * eta_los - (1 - p) * eta_nlos) / 20)
        assert abs(theta[np.argmax(radius)] - got) < 0.002


def test_al_hourani_optimal_elevation_vectorised_and_jitted():
    a, b, eta_los, eta_nlos = (
        jnp.asarray(col, jnp.float32) for col in zip(*C.AL_HOURANI_PRESETS.values(), strict=True)
    )
    got = np.asarray(jax.jit(C.al_hourani_optimal_elevation_deg)(a, b, eta_los, eta_nlos))
    np.testing.assert_allclose(got, [PUBLISHED_OPTIMAL_DEG[p] for p in PRESETS], atol=0.05)
    # Only eta_NLoS - eta_LoS matters: shift both by 7 dB.
    np.testing.assert_allclose(
        np.asarray(C.al_hourani_optimal_elevation_deg(a, b, eta_los + 7, eta_nlos + 7)), got, atol=1e-3
    )
    # No NLoS penalty: the widest circle is at grazing elevation.
    assert float(C.al_hourani_optimal_elevation_deg(9.61, 0.16, 20.0, 20.0)) < 0.3


def test_linear_average_does_not_give_the_papers_angles():
    # The Liu-style linear mean of the presets' excess losses moves the optimum by degrees
    # (suburban 27.0, urban 55.7, dense-urban 67.4): why "al-hourani" averages in dB.
    theta = np.arange(0.01, 90.0, 0.01)
    for preset in ("suburban", "urban", "dense-urban"):
        a, b, eta_los, eta_nlos = C.AL_HOURANI_PRESETS[preset]
        p = R.los_probability_al_hourani(theta, a, b)
        f_lin = 20 * np.log10(np.cos(np.radians(theta))) - 10 * np.log10(
            p * 10 ** (eta_los / 10) + (1 - p) * 10 ** (eta_nlos / 10)
        )
        assert abs(theta[np.argmax(f_lin)] - PUBLISHED_OPTIMAL_DEG[preset]) > 5.0


# (preset, d [m], theta [deg], f_c [Hz], PL [dB]), hand-computed:
#   FSPL = 20 log10(4 pi f_c d / c), P = 1 / (1 + a exp(-b (theta - a))), PL = FSPL + P eta_LoS + (1 - P) eta_NLoS.
AL_HOURANI_POINTS = [
    # urban, 1 km, 45 deg, 2 GHz: FSPL = 20 log10(83833.8) = 98.4684; exp(-0.16 * 35.39) = 0.0034742,
    # P = 1 / (1 + 9.61 * 0.0034742) = 0.96769; excess = 0.96769 * 1.0 + 0.03231 * 20 = 1.61385 -> 100.0822.
    ("urban", 1000.0, 45.0, 2e9, 100.08224),
    # suburban, 500 m, 10 deg: FSPL = 92.4478; exp(-0.43 * 5.12) = 0.110626, P = 0.649412;
    # excess = 0.649412 * 0.1 + 0.350588 * 21 = 7.42729 -> 99.8751.
    ("suburban", 500.0, 10.0, 2e9, 99.87508),
    # high-rise, 300 m, 80 deg: FSPL = 88.0108; exp(-0.08 * 52.77) = 0.0146751, P = 0.714488;
    # excess = 0.714488 * 2.3 + 0.285512 * 34 = 11.35074 -> 99.3615.
    ("high-rise", 300.0, 80.0, 2e9, 99.36155),
    # dense-urban, 2 km, 30 deg, 5.8 GHz: FSPL = 113.7369; exp(-0.11 * 17.92) = 0.139290, P = 0.372770;
    # excess = 0.372770 * 1.6 + 0.627230 * 23 = 15.02272 -> 128.7597.
    ("dense-urban", 2000.0, 30.0, 5.8e9, 128.75966),
]


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
@pytest.mark.parametrize("preset, d, theta, carrier, want", AL_HOURANI_POINTS)
def test_al_hourani_path_loss_hand_computed(m, preset, d, theta, carrier, want):
    params = C.AL_HOURANI_PRESETS[preset]
    assert abs(float(m.al_hourani_path_loss_db(d, theta, *params, carrier)) - want) < 2e-3
    assert_close(m.al_hourani_gain(d, theta, *params, carrier), 10 ** (-want / 10), rtol=5e-4)


def test_al_hourani_coverage_radius_inverts_the_path_loss():
    params = C.AL_HOURANI_PRESETS["urban"]
    theta = np.array([5.0, 20.0, 42.44, 70.0], np.float32)
    radius = np.asarray(C.al_hourani_coverage_radius_m(110.0, theta, *params))
    d = radius / np.cos(np.radians(theta))
    assert_close(C.al_hourani_path_loss_db(d, theta, *params), np.full(4, 110.0), rtol=1e-5)


# ----------------------------------------------------------------------------
# 3GPP TR 36.777 Annex B
# ----------------------------------------------------------------------------
# Table B-1 (scenario, h [m], d_2D [m], P_LoS), hand-computed with log10(50) = 1.698970,
# log10(100) = 2, log10(300) = 2.477121, log10(20) = 1.301030, log10(30) = 1.477121.
TR_LOS_POINTS = [
    # UMa-AV, h = 50: d1 = max(460 * 1.69897 - 700, 18) = 81.526, p1 = 4300 * 1.69897 - 3800 = 3505.57;
    # P = 81.526/200 + exp(-200/3505.57) (1 - 81.526/200) = 0.407631 + 0.944541 * 0.592369 = 0.967150.
    ("uma", 50.0, 200.0, 0.967150),
    # ... d_2D = 500: 0.163052 + exp(-500/3505.57) * 0.836948 = 0.888749.
    ("uma", 50.0, 500.0, 0.888749),
    ("uma", 50.0, 80.0, 1.0),  # d_2D <= d1
    # h = 100: d1 = 920 - 700 = 220, p1 = 8600 - 3800 = 4800; P(1 km) = 0.22 + exp(-1000/4800) * 0.78 = 0.853310.
    ("uma", 100.0, 1000.0, 0.853310),
    ("uma", 150.0, 3000.0, 1.0),  # 100 < h <= 300: always LoS
    # UMi-AV, h = 50: d1 = 294.05 * 1.69897 - 432.94 = 66.642, p1 = 233.98 * 1.69897 - 0.95 = 396.575;
    # P(200) = 0.333211 + exp(-200/396.575) * 0.666789 = 0.735896.
    ("umi", 50.0, 200.0, 0.735896),
    # h = 300: d1 = 295.458, p1 = 578.647; P(1 km) = 0.295458 + exp(-1000/578.647) * 0.704542 = 0.420591.
    ("umi", 300.0, 1000.0, 0.420591),
    # RMa-AV, h = 20: d1 = 1350.8 * 1.30103 - 1602 = 155.431, p1 = 15021 * 1.30103 - 16053 = 3489.77;
    # P(1 km) = 0.155431 + exp(-1000/3489.77) * 0.844569 = 0.789574.
    ("rma", 20.0, 1000.0, 0.789574),
    # h = 30: d1 = 393.295, p1 = 6134.84; P(2 km) = 0.196648 + exp(-2000/6134.84) * 0.803352 = 0.776508.
    ("rma", 30.0, 2000.0, 0.776508),
    ("rma", 60.0, 5000.0, 1.0),  # 40 < h <= 300: always LoS
    # h = 10 (the lower edge): p1 = max(15021 - 16053, 1000) = 1000, d1 = max(1350.8 - 1602, 18) = 18.
    ("rma", 10.0, 100.0, 0.18 + math.exp(-0.1) * 0.82),
]


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
@pytest.mark.parametrize("scenario, h, d2d, want", TR_LOS_POINTS)
def test_tr36777_los_probability_hand_computed(m, scenario, h, d2d, want):
    assert abs(float(m.tr36777_los_probability(d2d, h, scenario)) - want) < 2e-6


# Table B-2 (scenario, h [m], d_2D [m], PL_LoS, PL_NLoS) at 2 GHz: 20 log10(f_c) = 6.020600,
# 20 log10(40 pi 2 / 3) = 38.462372 (free space at 1 m); d_3D = sqrt(d_2D^2 + (h - 1.5)^2).
TR_PATH_LOSS_POINTS = [
    # UMa-AV, h = 50, d_2D = 200: d_3D = 205.7966, log10 = 2.313438;
    # LoS = 28 + 22 * 2.313438 + 6.0206 = 84.9162;
    # NLoS = -17.5 + (46 - 7 * 1.69897) * 2.313438 + 38.4624 = -17.5 + 34.10721 * 2.313438 + 38.4624 = 99.8673.
    ("uma", 50.0, 200.0, 84.91624, 99.86730),
    # UMa-AV, h = 100, d_2D = 1 km: d_3D = 1004.839, log10 = 3.002097; LoS = 100.0667,
    # NLoS = -17.5 + 32 * 3.002097 + 38.4624 = 117.0295.
    ("uma", 100.0, 1000.0, 100.06673, 117.02947),
    # UMi-AV, h = 50, d_2D = 200: free space = 20 * 2.313438 + 38.4624 = 84.7311;
    # 30.9 + (22.25 - 0.849485) * 2.313438 + 6.0206 = 86.4294 -> LoS = max = 86.4294;
    # NLoS' = 32.4 + (43.2 - 12.912172) * 2.313438 + 6.0206 = 108.4896 -> NLoS = max(86.43, 108.49).
    ("umi", 50.0, 200.0, 86.42937, 108.48962),
    # UMi-AV, h = 300, d_2D = 1 km: d_3D = 1043.601, log10 = 3.018534; LoS = 30.9 + 21.011439 * 3.018534
    # + 6.0206 = 100.3444 (free space 98.8331 is lower); NLoS = 32.4 + 24.373798 * 3.018534 + 6.0206 = 111.9940.
    ("umi", 300.0, 1000.0, 100.34435, 111.99399),
    # RMa-AV, h = 20, d_2D = 1 km: d_3D = 1000.1711, log10 = 3.000074; slope = max(23.9 - 2.341854, 20) = 21.558146;
    # LoS = 21.558146 * 3.000074 + 38.4624 = 103.1384; NLoS' = -12 + (35 - 6.895459) * 3.000074 + 38.4624 = 110.7781.
    ("rma", 20.0, 1000.0, 103.13841, 110.77808),
    # RMa-AV, h = 100, d_2D = 1 km: slope = 23.9 - 3.6 = 20.3, LoS = 20.3 * 3.002097 + 38.4624 = 99.4049;
    # NLoS' = -12 + 24.4 * 3.002097 + 38.4624 = 99.7135 (> LoS, so NLoS = 99.7135).
    ("rma", 100.0, 1000.0, 99.40493, 99.71353),
]


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
@pytest.mark.parametrize("scenario, h, d2d, pl_los, pl_nlos", TR_PATH_LOSS_POINTS)
def test_tr36777_path_loss_hand_computed(m, scenario, h, d2d, pl_los, pl_nlos):
    d3d = math.hypot(d2d, h - H_VEH)
    assert abs(float(m.tr36777_los_path_loss_db(d3d, h, 2e9, scenario)) - pl_los) < 2e-3
    assert abs(float(m.tr36777_nlos_path_loss_db(d3d, h, 2e9, scenario)) - pl_nlos) < 2e-3
    p = float(R.tr36777_los_probability(d2d, h, scenario))
    want = p * 10 ** (-pl_los / 10) + (1 - p) * 10 ** (-pl_nlos / 10)
    assert_close(m.tr36777_gain(d2d, d3d, h, 2e9, scenario), want, rtol=5e-4)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
def test_tr36777_branch_edges(m):
    # UMi-AV LoS takes the free-space branch at short range: h = 300, d_3D = 10 m:
    # free space = 20 + 38.4624 = 58.4624 > 30.9 + 21.011439 + 6.0206 = 57.9320.
    assert abs(float(m.tr36777_los_path_loss_db(10.0, 300.0, 2e9, "umi")) - 58.46237) < 2e-3
    # RMa-AV LoS slope floor at 20: h = 300 gives 23.9 - 4.458818 = 19.44 -> 20; d_3D = 1 km: 60 + 38.4624.
    assert abs(float(m.tr36777_los_path_loss_db(1000.0, 300.0, 2e9, "rma")) - 98.46237) < 2e-3
    # Heights are clamped to the aerial range: UMa-AV's P_LoS reads 5 m and 10 m as 22.5 m, its NLoS
    # formula (valid for 10 < h <= 100 m) reads 5 m as 10 m; UMi-AV reads 500 m as 300 m, RMa-AV 1 m as 10 m.
    assert_close(m.tr36777_los_probability(300.0, 5.0, "uma"), m.tr36777_los_probability(300.0, 22.5, "uma"))
    for low, high, scenario in ((5.0, 10.0, "uma"), (500.0, 300.0, "umi"), (1.0, 10.0, "rma")):
        assert_close(m.tr36777_los_probability(300.0, low, scenario), m.tr36777_los_probability(300.0, high, scenario))
        assert_close(
            m.tr36777_gain(300.0, 320.0, low, 2e9, scenario), m.tr36777_gain(300.0, 320.0, high, 2e9, scenario)
        )


@pytest.mark.parametrize("scenario", SCENARIOS)
def test_tr36777_matches_reference_on_random_inputs(scenario):
    rng = case_rng("tr36777" + scenario)
    n = 4096
    h = as_f32(rng.uniform(1.0, 400.0, n))  # beyond the range on both sides: clamped alike
    d2d = as_f32(rng.uniform(0.0, 5000.0, n))
    d2d[:16] = 0.0
    d3d = as_f32(np.hypot(d2d, h - H_VEH))
    carrier = as_f32(rng.uniform(0.7e9, 6e9, n))
    assert_close(
        C.tr36777_los_probability(d2d, h, scenario), R.tr36777_los_probability(d2d, h, scenario), rtol=1e-5, atol=1e-6
    )
    assert_close(
        C.tr36777_los_path_loss_db(d3d, h, carrier, scenario),
        R.tr36777_los_path_loss_db(d3d, h, carrier, scenario),
        rtol=1e-5,
    )
    assert_close(
        C.tr36777_nlos_path_loss_db(d3d, h, carrier, scenario),
        R.tr36777_nlos_path_loss_db(d3d, h, carrier, scenario),
        rtol=1e-5,
    )
    assert_close(
        C.tr36777_gain(d2d, d3d, h, carrier, scenario), R.tr36777_gain(d2d, d3d, h, carrier, scenario), rtol=2e-4
    )


@pytest.mark.parametrize("preset", PRESETS)
def test_al_hourani_matches_reference_on_random_inputs(preset):
    rng = case_rng("al-hourani" + preset)
    d = as_f32(rng.uniform(1.0, 5000.0, 4096))
    theta = as_f32(rng.uniform(0.0, 90.0, 4096))
    carrier = as_f32(rng.uniform(0.7e9, 6e9, 4096))
    params = C.AL_HOURANI_PRESETS[preset]
    assert_close(
        C.al_hourani_path_loss_db(d, theta, *params, carrier),
        R.al_hourani_path_loss_db(d, theta, *params, carrier),
        rtol=1e-6,
    )
    assert_close(
        C.al_hourani_gain(d, theta, *params, carrier), R.al_hourani_gain(d, theta, *params, carrier), rtol=1e-4
    )


def test_scenario_name_is_checked():
    with pytest.raises(ConfigError, match="scenario"):
        C.tr36777_los_probability(100.0, 50.0, "uma-av")


# ----------------------------------------------------------------------------
# Liu et al. (the default): unchanged
# ----------------------------------------------------------------------------
def test_liu_defaults_are_the_published_parameters():
    p = PhysicalParams()
    assert (p.liu_b1, p.liu_b2, p.liu_zeta_deg) == (0.36, 0.21, 0.0)
    params = make_params(make_synthetic_trace(seed=0, num_seeds=1, num_frames=2, num_slots=4))
    assert_close(params.mu_los, 10**0.3, rtol=1e-6)
    assert_close(params.mu_nlos, 10**2.3, rtol=1e-6)
    assert_close(params.eta_los_db, 3.0, rtol=1e-6)
    assert_close(params.eta_nlos_db, 23.0, rtol=1e-6)


@pytest.mark.parametrize("m", [C, R], ids=["jax", "numpy"])
@pytest.mark.parametrize("horizontal, height", [(0.0, 98.5), (100.0, 98.5), (300.0, 48.5), (250.0, 198.5)])
def test_liu_gain_unchanged(m, horizontal, height):
    # Liu et al. / Eq. (4)-(5): P = 0.36 theta^0.21, g = 1 / (K0 d^2 (P 10^0.3 + (1 - P) 10^2.3)).
    theta = math.degrees(math.atan2(height, max(horizontal, 1e-3)))
    d = math.hypot(horizontal, height)
    p = min(0.36 * theta**0.21, 1.0)
    k0 = (4 * math.pi * 2e9 / 299_792_458.0) ** 2
    want = 1.0 / (k0 * d**2 * (p * 10**0.3 + (1 - p) * 10**2.3))
    got = m.air_to_ground_gain(
        m.distance_3d(horizontal, height), m.los_probability_liu(m.elevation_deg(horizontal, height))
    )
    assert_close(got, want, rtol=2e-4)


# ----------------------------------------------------------------------------
# Validation at the configuration boundary
# ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, field",
    [
        ({"vehicle_height_m": -1.5}, "vehicle_height_m"),
        ({"bs_height_m": -25.0}, "bs_height_m"),
        ({"altitudes_m": (-50.0, 100.0)}, r"altitudes_m\[0\]"),
        ({"liu_zeta_deg": 95.0}, "liu_zeta_deg"),
        ({"liu_zeta_deg": -1.0}, "liu_zeta_deg"),
        ({"ah_a": -9.61}, "ah_a"),
        ({"ah_b": 0.0}, "ah_b"),
        ({"los_preset": "rural"}, "los_preset"),
    ],
)
def test_bad_physical_parameters_raise(kw, field):
    with pytest.raises(ConfigError, match=field):
        PhysicalParams(**kw)


def test_make_params_checks_altitudes_against_the_vehicle():
    trace = make_synthetic_trace(seed=0, num_seeds=1, num_frames=2, num_slots=4)
    with pytest.raises(ConfigError, match="altitudes_m"):
        make_params(trace, num_altitudes=2, altitudes_m=(1.0, 100.0))
    with pytest.raises(ConfigError, match="los_preset"):
        make_params(trace, los_preset="nowhere")


def test_bad_los_model_raises():
    with pytest.raises(ConfigError, match="los_model"):
        EnvConfig(los_model="3gpp-uma-av")
    for name in LOS_MODELS:
        assert EnvConfig(los_model=name).los_model == name
