"""UAV -> vehicle: the 3GPP TR 36.777 Annex B aerial-vehicle channel (UMa-AV, UMi-AV, RMa-AV).

Source: 3GPP TR 36.777 V15.0.0 (2017-12), "Study on Enhanced LTE Support for Aerial Vehicles",
Annex B: Table B-1 (LoS probability) and Table B-2 (path loss), the aerial branches. ``h`` is
the aerial UE's antenna height ``h_UT`` (m), ``d_2D`` / ``d_3D`` the horizontal / 3-D distance
(m) between the two antennas, ``f_c`` the carrier in GHz (``20 log10(40 pi f_c / 3)`` is the
free-space loss at 1 m with ``c = 3e8 m/s``). Shadow fading (the tables' sigma_SF) is not
applied: jaxmec's UAV link is the mean channel.

LoS probability, ``P(d1, p1) = 1`` for ``d_2D <= d1``, else ``d1 / d_2D + exp(-d_2D / p1) (1 - d1 / d_2D)``:

* UMa-AV: ``22.5 < h <= 100``: ``p1 = 4300 log10 h - 3800``, ``d1 = max(460 log10 h - 700, 18)``;
  ``100 < h <= 300``: 1.
* UMi-AV: ``22.5 < h <= 300``: ``p1 = 233.98 log10 h - 0.95``, ``d1 = max(294.05 log10 h - 432.94, 18)``.
* RMa-AV: ``10 < h <= 40``: ``p1 = max(15021 log10 h - 16053, 1000)``, ``d1 = max(1350.8 log10 h - 1602, 18)``;
  ``40 < h <= 300``: 1.

Path loss (dB):

* UMa-AV LoS (``22.5 < h <= 300``, ``d_2D <= 4 km``): ``28.0 + 22 log10 d_3D + 20 log10 f_c``;
  NLoS (``10 < h <= 100``): ``-17.5 + (46 - 7 log10 h) log10 d_3D + 20 log10(40 pi f_c / 3)``.
* UMi-AV LoS (``22.5 < h <= 300``, ``d_2D <= 4 km``):
  ``max(PL_FS, 30.9 + (22.25 - 0.5 log10 h) log10 d_3D + 20 log10 f_c)``, ``PL_FS`` the free-space
  loss; NLoS: ``max(PL_LoS, 32.4 + (43.2 - 7.6 log10 h) log10 d_3D + 20 log10 f_c)``.
* RMa-AV LoS (``10 < h <= 300``, ``d_2D <= 10 km``):
  ``max(23.9 - 1.8 log10 h, 20) log10 d_3D + 20 log10(40 pi f_c / 3)``;
  NLoS: ``max(PL_LoS, -12 + (35 - 5.3 log10 h) log10 d_3D + 20 log10(40 pi f_c / 3))``.

jaxmec's reading (docs/model.md):

* The link is the reciprocal of the TR's BS-to-aerial-UE link: the UAV is the aerial UE
  (``h`` = its altitude above ground), the vehicle antenna (``vehicle_height_m``, 1.5 m) takes
  the place of the BS (25 / 10 / 35 m in the TR), and ``d_3D`` is measured between the UAV and
  the vehicle antenna. The aerial formulas depend on the BS end only through ``d_3D``.
* Validity: below the aerial range (22.5 m for UMa/UMi, 10 m for RMa) the TR falls back to the
  terrestrial TR 38.901 models, which jaxmec does not implement; above 300 m the TR says
  nothing. ``h`` is **clamped** to ``[h_min, 300] m`` (UMa NLoS to ``[10, 100] m``, where its
  weight ``1 - P_LoS`` is already 0 above 100 m). Distances beyond 4 km / 10 km are
  extrapolated (the formulas stay finite and monotone); ``d_3D`` is clamped to >= 1 m.
  Nothing here returns NaN, and gradients are finite at every clamp and branch edge.
* Mean gain: the probability-weighted **linear** gain, the mean received power over the LoS
  state, ``g = P_LoS 10^(-PL_LoS/10) + (1 - P_LoS) 10^(-PL_NLoS/10)``.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

from jaxmec.errors import ConfigError
from jaxmec.sim.channel.units import LN10_OVER_10

Array = jax.Array
ArrayLike = jax.typing.ArrayLike

TR36777_SCENARIOS: tuple[str, ...] = ("uma", "umi", "rma")
"""The TR's three aerial scenarios (``los_model = "3gpp-<scenario>"``)."""
TR36777_HEIGHT_RANGE_M: dict[str, tuple[float, float]] = {
    "uma": (22.5, 300.0),
    "umi": (22.5, 300.0),
    "rma": (10.0, 300.0),
}
"""``scenario -> (h_min, h_max)`` (m): the aerial UE heights of Tables B-1 / B-2; heights are clamped to it."""
TR36777_MAX_HORIZONTAL_M: dict[str, float] = {"uma": 4000.0, "umi": 4000.0, "rma": 10000.0}
"""``scenario -> d_2D`` limit (m) of Table B-2 (larger distances are extrapolated)."""

_FS_1M_1GHZ_DB = 20.0 * math.log10(40.0 * math.pi / 3.0)
"""``20 log10(40 pi / 3)``: free-space loss at 1 m and 1 GHz with c = 3e8 m/s (dB)."""


def _check_scenario(scenario: str) -> None:
    if scenario not in TR36777_SCENARIOS:
        raise ConfigError(f"scenario: expected one of {', '.join(TR36777_SCENARIOS)}; got {scenario!r}")


def _height(uav_height_m: ArrayLike, scenario: str) -> Array:
    lo, hi = TR36777_HEIGHT_RANGE_M[scenario]
    return jnp.clip(jnp.asarray(uav_height_m, jnp.float32), lo, hi)


def _los_curve(d2d: Array, d1: Array, p1: Array) -> Array:
    """``1`` for ``d_2D <= d1``, else ``d1/d_2D + exp(-d_2D/p1)(1 - d1/d_2D)``, written without a division by 0."""
    ratio = d1 / jnp.maximum(d2d, d1)
    return ratio + jnp.exp(-d2d / p1) * (1.0 - ratio)


def tr36777_los_probability(horizontal_m: ArrayLike, uav_height_m: ArrayLike, scenario: str = "uma") -> Array:
    """LoS probability of TR 36.777 Table B-1 (aerial UE at ``uav_height_m``, 2-D distance ``horizontal_m``).

    See the module docstring for the three scenarios' ``p1`` and ``d1``; the height is clamped
    to the scenario's aerial range (`TR36777_HEIGHT_RANGE_M`). ``scenario`` is static.
    """
    _check_scenario(scenario)
    h = _height(uav_height_m, scenario)
    d2d = jnp.maximum(jnp.asarray(horizontal_m, jnp.float32), 0.0)
    lg = jnp.log10(h)
    if scenario == "uma":
        curve = _los_curve(d2d, jnp.maximum(460.0 * lg - 700.0, 18.0), 4300.0 * lg - 3800.0)
        return jnp.where(h > 100.0, 1.0, curve)
    if scenario == "umi":
        return _los_curve(d2d, jnp.maximum(294.05 * lg - 432.94, 18.0), 233.98 * lg - 0.95)
    curve = _los_curve(d2d, jnp.maximum(1350.8 * lg - 1602.0, 18.0), jnp.maximum(15021.0 * lg - 16053.0, 1000.0))
    return jnp.where(h > 40.0, 1.0, curve)


def _log_terms(distance_m: ArrayLike, carrier_hz: ArrayLike) -> tuple[Array, Array]:
    """``(log10 d_3D, 20 log10 f_c[GHz])`` with ``d_3D >= 1 m``."""
    d = jnp.maximum(jnp.asarray(distance_m, jnp.float32), 1.0)
    return jnp.log10(d), 20.0 * jnp.log10(jnp.asarray(carrier_hz, jnp.float32) * 1e-9)


def tr36777_los_path_loss_db(
    distance_m: ArrayLike, uav_height_m: ArrayLike, carrier_hz: ArrayLike = 2e9, scenario: str = "uma"
) -> Array:
    """LoS path loss (dB) of TR 36.777 Table B-2 at 3-D distance ``distance_m`` (m).

    UMa-AV: ``28.0 + 22 log10 d_3D + 20 log10 f_c``; UMi-AV: ``max(PL_FS, 30.9 + (22.25 - 0.5 log10 h) log10 d_3D
    + 20 log10 f_c)``; RMa-AV: ``max(23.9 - 1.8 log10 h, 20) log10 d_3D + 20 log10(40 pi f_c / 3)`` (``f_c`` in
    GHz, ``h`` the UAV height in m, ``PL_FS`` the free-space loss). Heights clamped to `TR36777_HEIGHT_RANGE_M`,
    ``d_3D`` to >= 1 m; ``scenario`` is static.
    """
    _check_scenario(scenario)
    h = _height(uav_height_m, scenario)
    lg_d, fc_db = _log_terms(distance_m, carrier_hz)
    if scenario == "uma":
        return 28.0 + 22.0 * lg_d + fc_db
    if scenario == "umi":
        free_space = 20.0 * lg_d + fc_db + _FS_1M_1GHZ_DB
        return jnp.maximum(free_space, 30.9 + (22.25 - 0.5 * jnp.log10(h)) * lg_d + fc_db)
    return jnp.maximum(23.9 - 1.8 * jnp.log10(h), 20.0) * lg_d + fc_db + _FS_1M_1GHZ_DB


def tr36777_nlos_path_loss_db(
    distance_m: ArrayLike, uav_height_m: ArrayLike, carrier_hz: ArrayLike = 2e9, scenario: str = "uma"
) -> Array:
    """NLoS path loss (dB) of TR 36.777 Table B-2 at 3-D distance ``distance_m`` (m).

    UMa-AV: ``-17.5 + (46 - 7 log10 h) log10 d_3D + 20 log10(40 pi f_c / 3)``; UMi-AV: ``max(PL_LoS, 32.4 +
    (43.2 - 7.6 log10 h) log10 d_3D + 20 log10 f_c)``; RMa-AV: ``max(PL_LoS, -12 + (35 - 5.3 log10 h) log10 d_3D
    + 20 log10(40 pi f_c / 3))``. UMa-AV's NLoS formula holds for 10 m < h <= 100 m: the height is clamped to that range
    (above 100 m UMa-AV is always LoS, so the NLoS value carries no weight in the mean gain).
    """
    _check_scenario(scenario)
    lg_d, fc_db = _log_terms(distance_m, carrier_hz)
    if scenario == "uma":
        h = jnp.clip(jnp.asarray(uav_height_m, jnp.float32), 10.0, 100.0)
        return -17.5 + (46.0 - 7.0 * jnp.log10(h)) * lg_d + fc_db + _FS_1M_1GHZ_DB
    h = _height(uav_height_m, scenario)
    los = tr36777_los_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario)
    if scenario == "umi":
        return jnp.maximum(los, 32.4 + (43.2 - 7.6 * jnp.log10(h)) * lg_d + fc_db)
    return jnp.maximum(los, -12.0 + (35.0 - 5.3 * jnp.log10(h)) * lg_d + fc_db + _FS_1M_1GHZ_DB)


def tr36777_gain(
    horizontal_m: ArrayLike,
    distance_m: ArrayLike,
    uav_height_m: ArrayLike,
    carrier_hz: ArrayLike = 2e9,
    scenario: str = "uma",
) -> Array:
    """Mean linear power gain of the TR 36.777 aerial link: ``P_LoS 10^(-PL_LoS/10) + (1 - P_LoS) 10^(-PL_NLoS/10)``.

    ``horizontal_m`` is ``d_2D`` (for ``P_LoS``), ``distance_m`` is ``d_3D`` (for the path
    losses), ``uav_height_m`` the UAV altitude above ground (``h_UT``). The mean received power
    over the LoS state (probability-weighted linear gain), computed as ``exp(-ln(10)/10 PL)``.
    """
    p = tr36777_los_probability(horizontal_m, uav_height_m, scenario)
    g_los = jnp.exp(-LN10_OVER_10 * tr36777_los_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario))
    g_nlos = jnp.exp(-LN10_OVER_10 * tr36777_nlos_path_loss_db(distance_m, uav_height_m, carrier_hz, scenario))
    return p * g_los + (1.0 - p) * g_nlos
