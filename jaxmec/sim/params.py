"""Dynamic parameters of the environment: the physical constants and the trace.

* `PhysicalParams` is what a user sets: the model's constants (docs/model.md) in the units of their
  names (SI; dB/dBm where the name says so), a frozen, validated dataclass (the ``env_params``
  table of a training config).
* `EnvParams` is what the jitted step reads: a ``flax.struct`` pytree of float32 arrays
  in SI units and linear ratios, plus the trace bank. One compiled step serves a whole sweep of
  these: vmap over a batch of ``EnvParams``.

`make_params` turns the first into the second for a trace; dB/dBm values are
converted once, here.

Several maps (a `MapSet`, ``--scenario grid10,berlin``): the params
hold the combined trace bank and the per-map geometry (`MapParams`, ``EnvParams.maps``;
``None`` for one map). `map_view` gives the params of one trace seed's map; the env, the
slot physics and the policies that read the geometry call it where they know the trace seed.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec.errors import ConfigError
from jaxmec.sim import channel
from jaxmec.traces.multimap import MapSet
from jaxmec.traces.schema import TraceBank
from jaxmec.validation import Validated, field_names, setting

_POS: dict[str, Any] = {"lo": 0.0, "lo_open": True}
_NONNEG: dict[str, Any] = {"lo": 0.0}


@dataclasses.dataclass(frozen=True)
class PhysicalParams(Validated):
    """The physical constants of the model (docs/model.md; defaults), in the units of their names.

    ``ah_a``, ``ah_b``, ``mu_los_db`` and ``mu_nlos_db`` default to ``None``: the
    ``los_preset`` (Al-Hourani et al.'s environment) sets them when given, else the model's
    values (urban S-curve, 3 / 23 dB excess losses); an explicit value always wins.
    ``los_model="liu"`` uses the excess losses as linear ratios (``EnvParams.mu_los``/``mu_nlos``),
    ``"al-hourani"`` the same dB values averaged in dB (``EnvParams.eta_los_db``/``eta_nlos_db``);
    the ``3gpp-*`` models use neither (only ``carrier_hz``, the altitudes and the distances).
    """

    bs_height_m: float = setting(25.0, **_POS)
    """Height of the BS antenna above ground (m)."""
    vehicle_height_m: float = setting(1.5, **_NONNEG)
    """Height of a vehicle's antenna above ground (m); below ``bs_height_m`` and every altitude level."""
    bs_power_w: float = setting(40.0, **_POS)
    """BS transmit power (W)."""
    bs_bandwidth_hz: float = setting(10e6, **_POS)
    """BS bandwidth (Hz), shared equally among the vehicles the BS serves."""
    bs_subchannels: float = setting(50.0, **_POS)
    """``X``, the BS's sub-channels in the paper's Eq. 2 (``EnvConfig.bs_model="paper"`` only)."""
    bs_noise_figure_db: float = 9.0
    """Noise figure of the vehicle receiver on the BS link (dB), added to ``noise_psd_dbm_hz``."""
    shadowing_sigma_db: float = setting(8.0, **_NONNEG)
    """Standard deviation of the BS link's log-normal shadowing (dB; drawn only with ``EnvConfig.shadowing``)."""
    uav_power_w: float = setting(1.0, **_POS)
    """Transmit power of each UAV (W)."""
    uav_bandwidth_hz: float = setting(5e6, **_POS)
    """Bandwidth of each UAV (Hz), shared equally among the vehicles that UAV serves."""
    uav_noise_figure_db: float = 7.0
    """Noise figure of the vehicle receiver on a UAV link (dB), added to ``noise_psd_dbm_hz``."""
    noise_psd_dbm_hz: float = channel.THERMAL_NOISE_DBM_HZ
    """Thermal noise power spectral density (dBm/Hz; -174 dBm/Hz, room temperature)."""
    carrier_hz: float = setting(2e9, **_POS)
    """Carrier frequency of the UAV links (Hz): the free-space constant ``K0 = (4 pi f_c / c)^2`` and the 3GPP
    models' path losses."""
    pathloss_exponent: float = setting(2.0, **_POS)
    """``alpha``, the path-loss exponent of the UAV links (``d^alpha``; 2 is free space)."""
    mu_los_db: float | None = None
    """Mean excess loss of a LoS UAV link (dB). ``None``: the ``los_preset``'s value, or 3 dB without a preset."""
    mu_nlos_db: float | None = None
    """Mean excess loss of an NLoS UAV link (dB). ``None``: the ``los_preset``'s value, or 23 dB without a
    preset."""
    liu_b1: float = setting(0.36, **_NONNEG)
    """``b1`` of the ``liu`` LoS probability ``P_LoS = clip(b1 (theta - zeta)^b2, 0, 1)`` (the paper's Eq. 4)."""
    liu_b2: float = setting(0.21, **_NONNEG)
    """``b2``, the exponent of the ``liu`` LoS probability."""
    liu_zeta_deg: float = setting(0.0, lo=0.0, hi=90.0)
    """``zeta`` (degrees), the elevation below which the ``liu`` LoS probability is 0."""
    ah_a: float | None = setting(None, **_POS)
    """``a`` of Al-Hourani et al.'s S-curve ``P_LoS = 1 / (1 + a exp(-b (theta - a)))``. ``None``: the
    ``los_preset``'s value, or the ``urban`` environment's without a preset."""
    ah_b: float | None = setting(None, **_POS)
    """``b`` of Al-Hourani et al.'s S-curve (1/degree). ``None``: as for ``ah_a``."""
    los_preset: str | None = setting(None, choices=tuple(channel.AL_HOURANI_PRESETS))
    """One of Al-Hourani et al.'s environments (``suburban``, ``urban``, ``dense-urban``, ``high-rise``): sets
    ``ah_a``, ``ah_b``, ``mu_los_db`` and ``mu_nlos_db`` where they are ``None``."""
    snr_threshold_db: float = 0.0
    """``gamma_th`` (dB): a link whose SNR is below it carries nothing, and a vehicle associates only with an
    access point at or above it."""
    coverage_radius_m: float = setting(300.0, **_POS)
    """Horizontal radius (m) around a UAV within which it may serve a vehicle; also the reach of the
    monitoring reward's coverage and of the observation's shortage flag."""
    sensing_range_m: float = setting(500.0, **_POS)
    """Partial observation (``EnvConfig.observe_others=False``): an agent's global map shows only the pooled
    cells whose centre lies within this horizontal distance (m)."""
    mos_rtt_s: float = setting(0.1, **_POS)
    """Round-trip time of the web-browsing MOS model (s)."""
    mos_file_size_bit: float = setting(8e6, **_POS)
    """Size of the web page the MOS model downloads (bit; 8e6 bit = 1 MB)."""
    mos_mss_bit: float = setting(11680.0, **_POS)
    """TCP maximum segment size of the MOS model (bit; 11680 bit = 1460 bytes)."""
    mos_c1: float = 1.120
    """``C1`` of ``MOS = clip(-C1 ln d + C2, 1, 4.5)``, ``d`` the page-load delay (s)."""
    mos_c2: float = 4.6746
    """``C2`` of the MOS formula."""
    poor_mos: float = 2.0
    """A vehicle whose MOS is below this counts as poor QoE (the observation's ``poor_qoe`` channel)."""
    shortage_density: float = 0.02
    """``lambda`` (vehicles per metre of lane): a block whose vehicle density exceeds it is short of resources
    (``EnvConfig.activation="shortage"``, the observation's shortage flag)."""
    reward_tolerance: float = setting(1e-3, **_NONNEG)
    """``reward="paper"``: the total MOS counts as unchanged within ``reward_tolerance * max(|previous|, 1)``."""
    reward_up: float = 0.8
    """``reward="paper"``: the reward when the total MOS rose."""
    reward_flat: float = -0.1
    """``reward="paper"``: the reward when the total MOS stayed equal within the tolerance."""
    reward_down: float = -0.8
    """``reward="paper"``: the reward when the total MOS fell."""
    monitoring_beta: float = setting(1.0, **_NONNEG)
    """``reward="monitoring"``: ``beta``, the growth of a raster cell's penalty per slot no active UAV covers it."""
    monitoring_r_max: float = setting(10.0, **_POS)
    """``reward="monitoring"``: ``R_max``, the cap of a cell's penalty."""
    altitudes_m: tuple[float, ...] | None = setting(None, lo=0.0, lo_open=True)
    """The heights (m) of the lattice's altitude levels, increasing, one per ``EnvConfig.num_altitudes``.
    ``None``: 50, 100, 150, ... m."""
    bs_position_m: tuple[float, float] | None = None
    """``(x, y)`` of the BS in area coordinates (m). ``None``: the trace's BS position (each map's own for several
    maps)."""
    deployment_cells: tuple[tuple[int, int, int], ...] | None = setting(None, lo=0)
    """``N`` lattice cells ``(x, y, altitude level)`` of the ``fixed`` / ``qlearning`` deployments; ``None`` for
    the other deployments."""

    def check(self) -> None:
        if self.vehicle_height_m >= self.bs_height_m:
            raise ConfigError("vehicle_height_m: must be below bs_height_m")
        if self.altitudes_m is not None and list(self.altitudes_m) != sorted(self.altitudes_m):
            raise ConfigError(f"altitudes_m: expected increasing levels, got {list(self.altitudes_m)}")

    def resolved_los(self) -> dict[str, float]:
        """``ah_a``, ``ah_b``, ``mu_los_db``, ``mu_nlos_db``: explicit value > ``los_preset`` > the model's default."""
        if self.los_preset is not None:
            pre = channel.AL_HOURANI_PRESETS[self.los_preset]
            base = {"ah_a": pre.a, "ah_b": pre.b, "mu_los_db": pre.eta_los_db, "mu_nlos_db": pre.eta_nlos_db}
        else:
            urban = channel.AL_HOURANI_PRESETS["urban"]
            base = {"ah_a": urban.a, "ah_b": urban.b, "mu_los_db": 3.0, "mu_nlos_db": 23.0}
        return {k: (v if getattr(self, k) is None else float(getattr(self, k))) for k, v in base.items()}


#: Names accepted as ``env_params`` keys (the `PhysicalParams` fields).
PHYSICAL_NAMES: tuple[str, ...] = field_names(PhysicalParams)


@struct.dataclass
class EnvParams:
    """Dynamic environment parameters: a pytree of float32 arrays (SI units, linear ratios) and the trace.

    Everything here may be vmapped (e.g. a sweep of powers or LoS presets) without recompiling. Build it with
    `make_params` (or ``UAVMecEnv.default_params``) from `PhysicalParams`, which holds the
    defaults and the user-facing units (dB values are converted to linear ratios there).
    """

    trace: TraceBank
    """The traffic the env replays (a `TraceBank` on device; several maps: the combined
    bank)."""
    bs_position_m: Any
    """``[2]`` BS position in area coordinates (m)."""
    bs_height_m: Any
    """BS antenna height (m)."""
    vehicle_height_m: Any
    """Vehicle antenna height (m)."""
    bs_power_w: Any
    """BS transmit power (W)."""
    bs_bandwidth_hz: Any
    """BS bandwidth (Hz)."""
    bs_subchannels: Any
    """``X``, the BS's sub-channels (``bs_model="paper"``)."""
    bs_noise_psd_w_hz: Any
    """Noise PSD of the BS link (W/Hz): thermal noise plus the noise figure."""
    shadowing_sigma_db: Any
    """Standard deviation of the BS link's log-normal shadowing (dB; ``EnvConfig.shadowing``)."""
    uav_power_w: Any
    """Transmit power per UAV (W)."""
    uav_bandwidth_hz: Any
    """Bandwidth per UAV (Hz)."""
    uav_noise_psd_w_hz: Any
    """Noise PSD of a UAV link (W/Hz): thermal noise plus the noise figure."""
    carrier_hz: Any
    """Carrier frequency of the UAV links (Hz)."""
    pathloss_exponent: Any
    """``alpha``, the path-loss exponent of the UAV links."""
    mu_los: Any
    """Mean excess loss of a LoS UAV link, a linear power ratio (``los_model="liu"``)."""
    mu_nlos: Any
    """Mean excess loss of an NLoS UAV link, a linear power ratio (``los_model="liu"``)."""
    eta_los_db: Any
    """The same LoS excess loss in dB (``los_model="al-hourani"`` averages the path loss in dB)."""
    eta_nlos_db: Any
    """The same NLoS excess loss in dB."""
    liu_b1: Any
    """``b1`` of the ``liu`` LoS probability."""
    liu_b2: Any
    """``b2`` of the ``liu`` LoS probability."""
    liu_zeta_deg: Any
    """``zeta`` of the ``liu`` LoS probability (degrees)."""
    ah_a: Any
    """``a`` of Al-Hourani et al.'s S-curve."""
    ah_b: Any
    """``b`` of Al-Hourani et al.'s S-curve (1/degree)."""
    snr_threshold: Any
    """``gamma_th``, the SNR threshold (linear)."""
    coverage_radius_m: Any
    """Horizontal coverage radius of a UAV (m)."""
    sensing_range_m: Any
    """Partial observation: the global-map range of an agent (m)."""
    altitudes_m: Any
    """``[G_h]`` heights of the lattice's altitude levels (m)."""
    mos_rtt_s: Any
    """Round-trip time of the MOS model (s)."""
    mos_file_size_bit: Any
    """Web page size of the MOS model (bit)."""
    mos_mss_bit: Any
    """TCP maximum segment size of the MOS model (bit)."""
    mos_c1: Any
    """``C1`` of ``MOS = clip(-C1 ln d + C2, 1, 4.5)``."""
    mos_c2: Any
    """``C2`` of the MOS formula."""
    poor_mos: Any
    """MOS below this counts as poor QoE in the observation."""
    shortage_density: Any
    """``lambda``, the block density above which a block is short of resources (vehicles per metre of lane)."""
    reward_tolerance: Any
    """Relative tolerance of "unchanged" in the ``paper`` reward."""
    reward_up: Any
    """``paper`` reward when the total MOS rose."""
    reward_flat: Any
    """``paper`` reward when the total MOS stayed equal within the tolerance."""
    reward_down: Any
    """``paper`` reward when the total MOS fell."""
    monitoring_beta: Any
    """``monitoring`` reward: penalty growth per uncovered slot."""
    monitoring_r_max: Any
    """``monitoring`` reward: the penalty's cap."""
    deployment_cells: Any = None
    """``[N, 3]`` int32 lattice cells (x, y, altitude level) of the ``fixed`` / ``qlearning`` deployments;
    ``[0, 3]`` when not given (the other deployments ignore it)."""
    maps: Any = None
    """The per-map geometry of a multi-map trace (`MapParams`); ``None`` for one map."""


@struct.dataclass
class MapParams:
    """The per-map geometry of ``P`` combined maps (`MapSet`), on device.

    ``seed_map [S]`` int32 (each trace seed's map), ``seed_start [P]`` / ``seed_count [P]`` int32,
    ``area [P, 2]`` (m), ``bs_position_m [P, 2]`` (m), ``block_centres [P, K, 2]`` (m),
    ``block_lane_length [P, K]`` (m), ``block_mask [P, K]`` bool (False: a padded block),
    ``num_slots [P]`` float32 (each map's own vehicle slots ``M_p``). ``index`` is the int32 map of a
    `map_view` and ``None`` in the params themselves.
    """

    seed_map: Any
    seed_start: Any
    seed_count: Any
    area: Any
    bs_position_m: Any
    block_centres: Any
    block_lane_length: Any
    block_mask: Any
    num_slots: Any
    index: Any = None


def map_params(maps: MapSet) -> MapParams:
    """The device arrays of ``maps``' per-map geometry."""
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    return MapParams(
        seed_map=jnp.asarray(maps.seed_map, jnp.int32),
        seed_start=jnp.asarray(maps.seed_start, jnp.int32),
        seed_count=jnp.asarray(maps.seed_count, jnp.int32),
        area=f32(maps.area),
        bs_position_m=f32(maps.bs_position),
        block_centres=f32(maps.block_centres),
        block_lane_length=f32(maps.block_lane_length),
        block_mask=jnp.asarray(maps.block_mask, bool),
        num_slots=f32(maps.num_slots),
    )


def map_view(params: EnvParams, trace_seed: Any) -> EnvParams:
    """The params as the map of trace seed ``trace_seed`` (int32 scalar) sees them.

    ``trace.area``, ``trace.bs_position``, ``trace.block_centres``, ``trace.block_lane_length`` and
    ``bs_position_m`` become that map's (small gathers) and ``maps.index`` its index. The params
    themselves for one map (``params.maps is None``); idempotent.
    """
    maps = params.maps
    if maps is None:
        return params
    p = maps.seed_map[trace_seed]
    trace = dataclasses.replace(
        params.trace,
        area=maps.area[p],
        bs_position=maps.bs_position_m[p],
        block_centres=maps.block_centres[p],
        block_lane_length=maps.block_lane_length[p],
    )
    return dataclasses.replace(
        params, trace=trace, bs_position_m=maps.bs_position_m[p], maps=dataclasses.replace(maps, index=p)
    )


def _view_index(params: EnvParams) -> Any:
    if params.maps.index is None:
        raise ConfigError("params: multi-map params must be viewed for one trace seed first (map_view)")
    return params.maps.index


def vehicle_slots(params: EnvParams, num_slots: int) -> Any:
    """The vehicle slots ``M`` of the params' map: ``num_slots`` (the trace's) for one map, else the
    viewed map's own ``M_p`` (float32 scalar)."""
    return num_slots if params.maps is None else params.maps.num_slots[_view_index(params)]


def coverage_radius_sq_m2(params: EnvParams) -> Any:
    """The coverage radius squared, signed: ``r |r|`` (m^2). Coverage tests compare squared distances with it, so a
    negative radius (`jaxmec.agents.oracle.bs_only_params`: no UAV serves) covers nothing, as ``distance <= r``
    does; ``r ** 2`` would cover every vehicle within ``|r|`` of a UAV. Equal to ``r * r`` bit for bit for
    ``r >= 0``."""
    r = params.coverage_radius_m
    return r * jnp.abs(r)


def block_mask(params: EnvParams) -> Any:
    """``[K]`` bool, the viewed map's real blocks (False: padding); ``None`` for one map."""
    return None if params.maps is None else params.maps.block_mask[_view_index(params)]


def draw_trace_seed(key: Any, params: EnvParams, num_seeds: int) -> Any:
    """int32 trace seed drawn uniformly over ``num_seeds`` (one map), or a map uniformly over the maps
    and then a seed of that map uniformly (several maps)."""
    maps = params.maps
    if maps is None:
        return jax.random.randint(key, (), 0, num_seeds)
    k_map, k_seed = jax.random.split(key)
    p = jax.random.randint(k_map, (), 0, maps.seed_count.shape[0])
    return maps.seed_start[p] + jax.random.randint(k_seed, (), 0, maps.seed_count[p])


def _with_overrides(p: PhysicalParams, overrides: dict[str, Any]) -> PhysicalParams:
    """``p`` with ``overrides`` (`PhysicalParams` field names; lists, as TOML gives them, become tuples);
    ConfigError naming the unknown ones."""
    unknown = sorted(set(overrides) - set(PHYSICAL_NAMES))
    if unknown:
        raise ConfigError(
            f"unknown environment parameter(s) {', '.join(unknown)}; expected some of {', '.join(PHYSICAL_NAMES)}"
        )
    if not overrides:
        return p
    conv: dict[str, Any] = {
        k: (
            tuple(tuple(c) for c in v)
            if k == "deployment_cells" and v is not None
            else tuple(v)
            if isinstance(v, list)
            else v
        )
        for k, v in overrides.items()
    }
    return dataclasses.replace(p, **conv)


def _altitudes(p: PhysicalParams, num_altitudes: int) -> tuple[float, ...]:
    """The lattice's altitudes (m): ``p.altitudes_m``, or 50 m, 100 m, ...; checked against the level count and
    the vehicles' height."""
    altitudes = p.altitudes_m if p.altitudes_m is not None else tuple(50.0 * (i + 1) for i in range(num_altitudes))
    if len(altitudes) != num_altitudes:
        raise ConfigError(
            f"altitudes_m: expected {num_altitudes} levels (EnvConfig.num_altitudes), got {len(altitudes)}"
        )
    if altitudes and min(altitudes) <= p.vehicle_height_m:
        raise ConfigError(
            f"altitudes_m: every level must be above vehicle_height_m ({p.vehicle_height_m} m), got {min(altitudes)} m"
        )
    return altitudes


def _bs_position(p: PhysicalParams, trace: TraceBank, maps: MapSet | None) -> tuple[float, ...]:
    """The BS position (m): ``p.bs_position_m`` or the trace's; inside the area, and left unset with several maps."""
    if maps is not None and p.bs_position_m is not None:
        raise ConfigError(
            f"bs_position_m: the scenario has {maps.num_maps} maps ({', '.join(maps.names)}), each with its own "
            "BS position (its trace's default); leave bs_position_m unset for a multi-map scenario"
        )
    area = np.asarray(trace.area, np.float64)
    bs = p.bs_position_m if p.bs_position_m is not None else tuple(np.asarray(trace.bs_position, np.float64))
    for i, v in enumerate(bs):
        if not 0.0 <= float(v) <= float(area[i]):
            raise ConfigError(f"bs_position_m[{i}]: {v} m lies outside the area [0, {area[i]}] m")
    return tuple(bs)


def make_params(
    trace: TraceBank | MapSet, physical: PhysicalParams | None = None, num_altitudes: int = 4, **overrides: Any
) -> EnvParams:
    """Validated `EnvParams` for ``trace`` from ``physical`` (default: the model's defaults) plus ``overrides``.

    ``overrides`` take `PhysicalParams` field names (e.g. ``uav_power_w=2.0``,
    ``los_preset="high-rise"``); ``num_altitudes`` is the lattice's level count (checked
    against ``altitudes_m``). ``trace`` may be a `MapSet` (several
    maps: ``EnvParams.maps`` is set; ``bs_position_m`` must then be left to each map's default).
    """
    maps, bank = (trace, trace.bank) if isinstance(trace, MapSet) else (None, trace)
    p = _with_overrides(physical or PhysicalParams(), overrides)
    altitudes = _altitudes(p, num_altitudes)
    bs = _bs_position(p, bank, maps)
    los = p.resolved_los()
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    on_device: dict[str, Any] = {k: jnp.asarray(v) for k, v in bank.arrays().items()}
    trace_dev = dataclasses.replace(bank, **on_device)
    cells = p.deployment_cells
    return EnvParams(
        trace=trace_dev,
        bs_position_m=f32(bs),
        bs_height_m=f32(p.bs_height_m),
        vehicle_height_m=f32(p.vehicle_height_m),
        bs_power_w=f32(p.bs_power_w),
        bs_bandwidth_hz=f32(p.bs_bandwidth_hz),
        bs_subchannels=f32(p.bs_subchannels),
        bs_noise_psd_w_hz=f32(channel.noise_psd_w_per_hz(p.bs_noise_figure_db, p.noise_psd_dbm_hz)),
        shadowing_sigma_db=f32(p.shadowing_sigma_db),
        uav_power_w=f32(p.uav_power_w),
        uav_bandwidth_hz=f32(p.uav_bandwidth_hz),
        uav_noise_psd_w_hz=f32(channel.noise_psd_w_per_hz(p.uav_noise_figure_db, p.noise_psd_dbm_hz)),
        carrier_hz=f32(p.carrier_hz),
        pathloss_exponent=f32(p.pathloss_exponent),
        mu_los=f32(channel.db_to_linear(los["mu_los_db"])),
        mu_nlos=f32(channel.db_to_linear(los["mu_nlos_db"])),
        eta_los_db=f32(los["mu_los_db"]),
        eta_nlos_db=f32(los["mu_nlos_db"]),
        liu_b1=f32(p.liu_b1),
        liu_b2=f32(p.liu_b2),
        liu_zeta_deg=f32(p.liu_zeta_deg),
        ah_a=f32(los["ah_a"]),
        ah_b=f32(los["ah_b"]),
        snr_threshold=f32(channel.db_to_linear(p.snr_threshold_db)),
        coverage_radius_m=f32(p.coverage_radius_m),
        sensing_range_m=f32(p.sensing_range_m),
        altitudes_m=f32(altitudes),
        mos_rtt_s=f32(p.mos_rtt_s),
        mos_file_size_bit=f32(p.mos_file_size_bit),
        mos_mss_bit=f32(p.mos_mss_bit),
        mos_c1=f32(p.mos_c1),
        mos_c2=f32(p.mos_c2),
        poor_mos=f32(p.poor_mos),
        shortage_density=f32(p.shortage_density),
        reward_tolerance=f32(p.reward_tolerance),
        reward_up=f32(p.reward_up),
        reward_flat=f32(p.reward_flat),
        reward_down=f32(p.reward_down),
        monitoring_beta=f32(p.monitoring_beta),
        monitoring_r_max=f32(p.monitoring_r_max),
        deployment_cells=(jnp.zeros((0, 3), jnp.int32) if cells is None else jnp.asarray(cells, jnp.int32)),
        maps=None if maps is None else map_params(maps),
    )
