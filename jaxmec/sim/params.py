"""Dynamic parameters of the environment: the physical constants and the trace.

* :class:`PhysicalParams` is what a user sets: MODEL.md's constants in the units of their
  names (SI; dB/dBm where the name says so), a frozen, validated dataclass (the ``env_params``
  table of a training config).
* :class:`EnvParams` is what the jitted step reads: a ``flax.struct`` pytree of float32 arrays
  in SI units and linear ratios, plus the trace bank. One compiled step serves a whole sweep of
  these: vmap over a batch of ``EnvParams``.

:func:`make_params` turns the first into the second for a trace; dB/dBm values are
converted once, here.

Several maps (a :class:`~jaxmec.traces.multimap.MapSet`, ``--scenario grid10,berlin``): the params
hold the combined trace bank and the per-map geometry (:class:`MapParams`, ``EnvParams.maps``;
``None`` for one map). :func:`map_view` gives the params of one trace seed's map; the env, the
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

_POS = {"lo": 0.0, "lo_open": True}
_NONNEG = {"lo": 0.0}


@dataclasses.dataclass(frozen=True)
class PhysicalParams(Validated):
    """The physical constants of MODEL.md (defaults), in the units of their names.

    ``ah_a``, ``ah_b``, ``mu_los_db`` and ``mu_nlos_db`` default to ``None``: the
    ``los_preset`` (Al-Hourani et al.'s environment) sets them when given, else MODEL.md's
    values (urban S-curve, 3 / 23 dB excess losses); an explicit value always wins.
    ``los_model="liu"`` uses the excess losses as linear ratios (``EnvParams.mu_los``/``mu_nlos``),
    ``"al-hourani"`` the same dB values averaged in dB (``EnvParams.eta_los_db``/``eta_nlos_db``);
    the ``3gpp-*`` models use neither (only ``carrier_hz``, the altitudes and the distances).
    ``altitudes_m`` defaults to 50, 100, 150, ... m (one per lattice level),
    ``bs_position_m`` to the trace's BS position, ``deployment_cells`` (``[N, 3]`` lattice
    cells of the ``fixed`` / ``qlearning`` deployments) to none.
    """

    bs_height_m: float = setting(25.0, **_POS)
    vehicle_height_m: float = setting(1.5, **_NONNEG)
    bs_power_w: float = setting(40.0, **_POS)
    bs_bandwidth_hz: float = setting(10e6, **_POS)
    bs_subchannels: float = setting(50.0, **_POS)
    bs_noise_figure_db: float = 9.0
    shadowing_sigma_db: float = setting(8.0, **_NONNEG)
    uav_power_w: float = setting(1.0, **_POS)
    uav_bandwidth_hz: float = setting(5e6, **_POS)
    uav_noise_figure_db: float = 7.0
    noise_psd_dbm_hz: float = channel.THERMAL_NOISE_DBM_HZ
    carrier_hz: float = setting(2e9, **_POS)
    pathloss_exponent: float = setting(2.0, **_POS)
    mu_los_db: float | None = None
    mu_nlos_db: float | None = None
    liu_b1: float = setting(0.36, **_NONNEG)
    liu_b2: float = setting(0.21, **_NONNEG)
    liu_zeta_deg: float = setting(0.0, lo=0.0, hi=90.0)
    ah_a: float | None = setting(None, **_POS)
    ah_b: float | None = setting(None, **_POS)
    los_preset: str | None = setting(None, choices=tuple(channel.AL_HOURANI_PRESETS))
    snr_threshold_db: float = 0.0
    coverage_radius_m: float = setting(300.0, **_POS)
    #: Partial observation (``EnvConfig.observe_others=False``): an agent's global map shows only the
    #: pooled cells whose centre lies within this horizontal distance (m).
    sensing_range_m: float = setting(500.0, **_POS)
    mos_rtt_s: float = setting(0.1, **_POS)
    mos_file_size_bit: float = setting(8e6, **_POS)
    mos_mss_bit: float = setting(11680.0, **_POS)
    mos_c1: float = 1.120
    mos_c2: float = 4.6746
    poor_mos: float = 2.0
    shortage_density: float = 0.02
    reward_tolerance: float = setting(1e-3, **_NONNEG)
    reward_up: float = 0.8
    reward_flat: float = -0.1
    reward_down: float = -0.8
    monitoring_beta: float = setting(1.0, **_NONNEG)
    monitoring_r_max: float = setting(10.0, **_POS)
    altitudes_m: tuple[float, ...] | None = setting(None, lo=0.0, lo_open=True)
    bs_position_m: tuple[float, float] | None = None
    deployment_cells: tuple[tuple[int, int, int], ...] | None = setting(None, lo=0)

    def check(self) -> None:
        if self.vehicle_height_m >= self.bs_height_m:
            raise ConfigError("vehicle_height_m: must be below bs_height_m")
        if self.altitudes_m is not None and list(self.altitudes_m) != sorted(self.altitudes_m):
            raise ConfigError(f"altitudes_m: expected increasing levels, got {list(self.altitudes_m)}")

    def resolved_los(self) -> dict[str, float]:
        """``ah_a``, ``ah_b``, ``mu_los_db``, ``mu_nlos_db``: explicit value > ``los_preset`` > MODEL.md default."""
        if self.los_preset is not None:
            pre = channel.AL_HOURANI_PRESETS[self.los_preset]
            base = {"ah_a": pre.a, "ah_b": pre.b, "mu_los_db": pre.eta_los_db, "mu_nlos_db": pre.eta_nlos_db}
        else:
            urban = channel.AL_HOURANI_PRESETS["urban"]
            base = {"ah_a": urban.a, "ah_b": urban.b, "mu_los_db": 3.0, "mu_nlos_db": 23.0}
        return {k: (v if getattr(self, k) is None else float(getattr(self, k))) for k, v in base.items()}


#: Names accepted as ``env_params`` keys (the :class:`PhysicalParams` fields).
PHYSICAL_NAMES: tuple[str, ...] = field_names(PhysicalParams)


@struct.dataclass
class EnvParams:
    """Dynamic environment parameters: a pytree of float32 arrays (SI units, linear ratios).

    Everything here may be vmapped (e.g. a sweep of powers or LoS presets)
    without recompiling. ``trace`` holds the traffic (a :class:`TraceBank`).
    """

    trace: TraceBank
    bs_position_m: Any  # [2] m, area coordinates
    bs_height_m: Any  # m
    vehicle_height_m: Any  # m (antenna height)
    bs_power_w: Any  # W
    bs_bandwidth_hz: Any  # Hz
    bs_subchannels: Any  # X, sub-channels of the BS (bs_model="paper")
    bs_noise_psd_w_hz: Any  # W/Hz, thermal + noise figure
    shadowing_sigma_db: Any  # dB, BS-link log-normal shadowing (config.shadowing)
    uav_power_w: Any  # W per UAV
    uav_bandwidth_hz: Any  # Hz per UAV
    uav_noise_psd_w_hz: Any  # W/Hz
    carrier_hz: Any  # Hz
    pathloss_exponent: Any  # alpha
    mu_los: Any  # excess loss LoS, linear power ratio
    mu_nlos: Any  # excess loss NLoS, linear power ratio
    eta_los_db: Any  # the same LoS excess loss in dB (los_model="al-hourani" averages in dB)
    eta_nlos_db: Any  # the same NLoS excess loss in dB
    liu_b1: Any
    liu_b2: Any
    liu_zeta_deg: Any  # deg
    ah_a: Any  # Al-Hourani S-curve a
    ah_b: Any  # Al-Hourani S-curve b
    snr_threshold: Any  # gamma_th, linear
    coverage_radius_m: Any  # horizontal coverage radius of a UAV (m)
    sensing_range_m: Any  # partial observation: global-map range of an agent (m)
    altitudes_m: Any  # [G_h] lattice altitude levels (m)
    mos_rtt_s: Any
    mos_file_size_bit: Any
    mos_mss_bit: Any
    mos_c1: Any
    mos_c2: Any
    poor_mos: Any  # MOS below this counts as poor QoE in the observation
    shortage_density: Any  # lambda, veh/m
    reward_tolerance: Any  # relative tolerance of "equal" in the paper reward
    reward_up: Any  # paper reward when total MOS rose
    reward_flat: Any  # ... stayed equal within tolerance
    reward_down: Any  # ... fell
    monitoring_beta: Any  # penalty growth per uncovered slot
    monitoring_r_max: Any  # penalty cap
    #: ``[N, 3]`` int32 lattice cells (x, y, altitude level) of the ``fixed`` / ``qlearning``
    #: deployments; ``[0, 3]`` when not given (the other deployments ignore it).
    deployment_cells: Any = None
    #: The per-map geometry of a multi-map trace (:class:`MapParams`); ``None`` for one map.
    maps: Any = None


@struct.dataclass
class MapParams:
    """The per-map geometry of ``P`` combined maps (:class:`~jaxmec.traces.multimap.MapSet`), on device.

    ``seed_map [S]`` int32 (each trace seed's map), ``seed_start [P]`` / ``seed_count [P]`` int32,
    ``area [P, 2]`` (m), ``bs_position_m [P, 2]`` (m), ``block_centres [P, K, 2]`` (m),
    ``block_lane_length [P, K]`` (m), ``block_mask [P, K]`` bool (False: a padded block),
    ``num_slots [P]`` float32 (each map's own vehicle slots ``M_p``). ``index`` is the int32 map of a
    :func:`map_view` and ``None`` in the params themselves.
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
    trace = params.trace.replace(
        area=maps.area[p],
        bs_position=maps.bs_position_m[p],
        block_centres=maps.block_centres[p],
        block_lane_length=maps.block_lane_length[p],
    )
    return params.replace(trace=trace, bs_position_m=maps.bs_position_m[p], maps=maps.replace(index=p))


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
    negative radius (:func:`jaxmec.agents.oracle.bs_only_params`: no UAV serves) covers nothing, as ``distance <= r``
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


def make_params(
    trace: TraceBank | MapSet, physical: PhysicalParams | None = None, num_altitudes: int = 4, **overrides: Any
) -> EnvParams:
    """Validated :class:`EnvParams` for ``trace`` from ``physical`` (default MODEL.md) plus ``overrides``.

    ``overrides`` take :class:`PhysicalParams` field names (e.g. ``uav_power_w=2.0``,
    ``los_preset="high-rise"``); ``num_altitudes`` is the lattice's level count (checked
    against ``altitudes_m``). ``trace`` may be a :class:`~jaxmec.traces.multimap.MapSet` (several
    maps: ``EnvParams.maps`` is set; ``bs_position_m`` must then be left to each map's default).
    """
    maps = trace if isinstance(trace, MapSet) else None
    trace = maps.bank if maps is not None else trace
    unknown = sorted(set(overrides) - set(PHYSICAL_NAMES))
    if unknown:
        raise ConfigError(
            f"unknown environment parameter(s) {', '.join(unknown)}; expected some of {', '.join(PHYSICAL_NAMES)}"
        )
    p = physical or PhysicalParams()
    if overrides:
        conv = {
            k: (
                tuple(tuple(c) for c in v)
                if k == "deployment_cells" and v is not None
                else tuple(v)
                if isinstance(v, list)
                else v
            )
            for k, v in overrides.items()
        }
        p = dataclasses.replace(p, **conv)
    altitudes = p.altitudes_m if p.altitudes_m is not None else tuple(50.0 * (i + 1) for i in range(num_altitudes))
    if len(altitudes) != num_altitudes:
        raise ConfigError(
            f"altitudes_m: expected {num_altitudes} levels (EnvConfig.num_altitudes), got {len(altitudes)}"
        )
    if altitudes and min(altitudes) <= p.vehicle_height_m:
        raise ConfigError(
            f"altitudes_m: every level must be above vehicle_height_m ({p.vehicle_height_m} m), got {min(altitudes)} m"
        )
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
    los = p.resolved_los()
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    trace_dev = trace.replace(**{k: jnp.asarray(v) for k, v in trace.arrays().items()})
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
