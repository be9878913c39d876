"""Static configuration and dynamic parameters of the environment.

* :class:`EnvConfig` is *static*: anything that fixes a shape or a branch
  (agent count, lattice, raster and window sizes, action set, reward and
  activation modes, model choices). It is a frozen, hashable dataclass,
  validated at construction with errors that name the field.
* :class:`EnvParams` is *dynamic*: a ``flax.struct`` pytree of float32 arrays
  (powers, bandwidths, thresholds, LoS constants, MOS constants...) plus the
  trace bank. One compiled step serves a whole sweep of these: vmap over a
  batch of ``EnvParams``.

Defaults are those of MODEL.md; dB/dBm values are converted once, here.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxmec import channel
from jaxmec.errors import ConfigError
from jaxmec.traces.schema import TraceBank

# ----------------------------------------------------------------------------
# Action sets: rows of (dx, dy, dh) lattice steps; row 0 is always "stay".
# ----------------------------------------------------------------------------
_NEIGHBOURS = [(dx, dy, dh) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dh in (-1, 0, 1)]
_NEIGHBOURS.remove((0, 0, 0))

ACTION_SETS: dict[str, np.ndarray] = {
    # Stay + the 8 compass moves at fixed altitude (the paper's trajectory problem).
    "planar9": np.array(
        [(0, 0, 0)] + [(dx, dy, 0) for dx in (-1, 0, 1) for dy in (-1, 0, 1) if (dx, dy) != (0, 0)],
        np.int32,
    ),
    # Stay + the 8 cube corners (the paper's Fig. 2 wording).
    "cube9": np.array(
        [(0, 0, 0)] + [(dx, dy, dh) for dx in (-1, 1) for dy in (-1, 1) for dh in (-1, 1)], np.int32
    ),
    # Stay, +-x, +-y, +-h (Liu et al., IEEE TVT 2019).
    "axis7": np.array(
        [(0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], np.int32
    ),
    # Stay + all 26 neighbours.
    "full27": np.array([(0, 0, 0)] + _NEIGHBOURS, np.int32),
}

#: ``fixed``: the cells in ``EnvParams.deployment_cells``; ``qlearning``: the same field, filled by the
#: Q-learning deployment search (``jaxmec.baselines.deployment``) when the runner builds the env.
DEPLOYMENTS = ("margin", "random", "kmeans", "fixed", "qlearning")
#: Observation-raster binning tolerance, in cells (5 cm at grid10's 50 m cells): positions this close
#: below a cell boundary count in the upper cell, so that one-ulp rounding differences between
#: compiled programs (1 vs 2 devices) cannot move a vehicle sitting on a boundary.
RASTER_BIN_EPS: float = 1e-3
#: Deployments that read ``EnvParams.deployment_cells``.
CELL_DEPLOYMENTS = ("fixed", "qlearning")
REWARDS = ("paper", "mos", "monitoring")
ACTIVATIONS = ("always", "shortage")
LOS_MODELS = ("liu", "al-hourani")
BS_MODELS = ("psd", "paper")
ASSOCIATIONS = ("max-snr",)


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Static environment configuration (shapes and branches). Hashable.

    Attributes:
      num_uavs: N, number of UAV agents (1..64).
      lattice_xy: (G_x, G_y) horizontal lattice cells over the area.
      num_altitudes: G_h, altitude levels (their heights are ``EnvParams.altitudes_m``).
      initial_altitude_m: deployments start at the level nearest this height (m).
      action_set: one of ``planar9`` (default), ``cube9``, ``axis7``, ``full27``.
      deployment: initial UAV placement, ``margin`` | ``random`` | ``kmeans`` | ``fixed`` |
        ``qlearning`` (the last two start from ``EnvParams.deployment_cells``).
      raster_size: R, the fine observation raster is R x R cells over the area.
      window_size: L (odd), the local observation window is L x L raster cells.
      global_size: G, the low-resolution global map is G x G (R % G == 0).
      episode_slots: T, slots per episode (truncation).
      reward: ``paper`` (Eq. 10), ``mos`` (mean MOS) or ``monitoring``.
      activation: ``always`` (all UAVs serve) or ``shortage`` (the first
        ``min(N, short blocks)`` serve).
      los_model: ``liu`` (the paper's Eq. 4) or ``al-hourani``.
      bs_model: ``psd`` (constant PSD) or ``paper`` (Eq. 2).
      association: ``max-snr``.
      shadowing: draw log-normal shadowing on the BS link every slot.
      monitoring_density_weight: weight the monitoring penalty by vehicle density.
    """

    num_uavs: int = 5
    lattice_xy: tuple[int, int] = (10, 10)
    num_altitudes: int = 4
    initial_altitude_m: float = 100.0
    action_set: str = "planar9"
    deployment: str = "margin"
    raster_size: int = 20
    window_size: int = 11
    global_size: int = 5
    episode_slots: int = 100
    reward: str = "paper"
    activation: str = "always"
    los_model: str = "liu"
    bs_model: str = "psd"
    association: str = "max-snr"
    shadowing: bool = False
    monitoring_density_weight: bool = False

    def __post_init__(self) -> None:
        _check_int("num_uavs", self.num_uavs, 1, 64)
        if not (isinstance(self.lattice_xy, tuple) and len(self.lattice_xy) == 2):
            raise ConfigError(f"lattice_xy: expected a pair (G_x, G_y) of ints, got {self.lattice_xy!r}")
        for i, g in enumerate(self.lattice_xy):
            _check_int(f"lattice_xy[{i}]", g, 1, 1024)
        _check_int("num_altitudes", self.num_altitudes, 1, 64)
        _check_float("initial_altitude_m", self.initial_altitude_m, positive=True)
        _check_choice("action_set", self.action_set, tuple(ACTION_SETS))
        _check_choice("deployment", self.deployment, DEPLOYMENTS)
        _check_int("raster_size", self.raster_size, 1, 4096)
        _check_int("window_size", self.window_size, 1, 4096)
        if self.window_size % 2 == 0:
            raise ConfigError(f"window_size: expected an odd number of cells, got {self.window_size}")
        if self.window_size > 2 * self.raster_size - 1:
            raise ConfigError(
                f"window_size: {self.window_size} is larger than 2 * raster_size - 1 = "
                f"{2 * self.raster_size - 1}; the window would see only padding"
            )
        _check_int("global_size", self.global_size, 1, 4096)
        if self.raster_size % self.global_size:
            raise ConfigError(
                f"global_size: raster_size ({self.raster_size}) must be a multiple of global_size "
                f"({self.global_size}) for average pooling"
            )
        for i, g in enumerate(self.lattice_xy):
            if g > self.raster_size:
                raise ConfigError(
                    f"lattice_xy[{i}]: the lattice ({g} cells) is finer than the raster "
                    f"(raster_size = {self.raster_size}); UAVs would share raster cells ambiguously"
                )
        _check_int("episode_slots", self.episode_slots, 1, 1_000_000)
        _check_choice("reward", self.reward, REWARDS)
        _check_choice("activation", self.activation, ACTIVATIONS)
        _check_choice("los_model", self.los_model, LOS_MODELS)
        _check_choice("bs_model", self.bs_model, BS_MODELS)
        _check_choice("association", self.association, ASSOCIATIONS)
        if not isinstance(self.shadowing, bool):
            raise ConfigError(f"shadowing: expected a bool, got {self.shadowing!r}")
        if not isinstance(self.monitoring_density_weight, bool):
            raise ConfigError(f"monitoring_density_weight: expected a bool, got {self.monitoring_density_weight!r}")

    @property
    def num_actions(self) -> int:
        return int(ACTION_SETS[self.action_set].shape[0])


def _check_int(name: str, value: Any, lo: int, hi: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(f"{name}: expected an integer, got {value!r} ({type(value).__name__})")
    if not lo <= value <= hi:
        raise ConfigError(f"{name}: expected an integer in [{lo}, {hi}], got {value}")


def _check_float(name: str, value: Any, positive: bool = False, nonneg: bool = False) -> None:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ConfigError(f"{name}: expected a number, got {value!r} ({type(value).__name__})")
    if not math.isfinite(float(value)):
        raise ConfigError(f"{name}: expected a finite number, got {value}")
    if positive and value <= 0:
        raise ConfigError(f"{name}: expected a positive number, got {value}")
    if nonneg and value < 0:
        raise ConfigError(f"{name}: expected a non-negative number, got {value}")


def _check_choice(name: str, value: Any, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(f"{name}: expected one of {', '.join(choices)}; got {value!r}")


# ----------------------------------------------------------------------------
# Dynamic parameters
# ----------------------------------------------------------------------------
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
    liu_b1: Any
    liu_b2: Any
    liu_zeta_deg: Any  # deg
    ah_a: Any  # Al-Hourani S-curve a
    ah_b: Any  # Al-Hourani S-curve b
    snr_threshold: Any  # gamma_th, linear
    coverage_radius_m: Any  # horizontal coverage radius of a UAV (m)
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


#: User-facing defaults, in the units of their names (dB/dBm converted by make_params).
PHYSICAL_DEFAULTS: dict[str, float] = {
    "bs_height_m": 25.0,
    "vehicle_height_m": 1.5,
    "bs_power_w": 40.0,
    "bs_bandwidth_hz": 10e6,
    "bs_subchannels": 50.0,
    "bs_noise_figure_db": 9.0,
    "shadowing_sigma_db": 8.0,
    "uav_power_w": 1.0,
    "uav_bandwidth_hz": 5e6,
    "uav_noise_figure_db": 7.0,
    "noise_psd_dbm_hz": channel.THERMAL_NOISE_DBM_HZ,
    "carrier_hz": 2e9,
    "pathloss_exponent": 2.0,
    "mu_los_db": 3.0,
    "mu_nlos_db": 23.0,
    "liu_b1": 0.36,
    "liu_b2": 0.21,
    "liu_zeta_deg": 0.0,
    "ah_a": channel.AL_HOURANI_PRESETS["urban"].a,
    "ah_b": channel.AL_HOURANI_PRESETS["urban"].b,
    "snr_threshold_db": 0.0,
    "coverage_radius_m": 300.0,
    "mos_rtt_s": 0.1,
    "mos_file_size_bit": 8e6,
    "mos_mss_bit": 11680.0,
    "mos_c1": 1.120,
    "mos_c2": 4.6746,
    "poor_mos": 2.0,
    "shortage_density": 0.02,
    "reward_tolerance": 1e-3,
    "reward_up": 0.8,
    "reward_flat": -0.1,
    "reward_down": -0.8,
    "monitoring_beta": 1.0,
    "monitoring_r_max": 10.0,
}

_POSITIVE = {
    "bs_height_m", "bs_power_w", "bs_bandwidth_hz", "bs_subchannels", "uav_power_w",
    "uav_bandwidth_hz", "carrier_hz", "pathloss_exponent", "coverage_radius_m", "mos_rtt_s",
    "mos_file_size_bit", "mos_mss_bit", "monitoring_r_max",
}
_NONNEG = {"vehicle_height_m", "shadowing_sigma_db", "liu_b1", "liu_b2", "reward_tolerance", "monitoring_beta"}


def make_params(
    trace: TraceBank,
    num_altitudes: int = 4,
    altitudes_m: tuple[float, ...] | None = None,
    bs_position_m: tuple[float, float] | None = None,
    los_preset: str | None = None,
    deployment_cells: Any = None,
    **overrides: float,
) -> EnvParams:
    """Build validated :class:`EnvParams` from MODEL.md defaults plus ``overrides``.

    ``overrides`` take the keys of :data:`PHYSICAL_DEFAULTS` (SI units; the
    ``*_db``/``*_dbm_hz`` keys in dB). ``los_preset`` (``suburban``, ``urban``,
    ``dense-urban``, ``high-rise``) sets the Al-Hourani S-curve and its excess
    losses together. ``altitudes_m`` defaults to 50, 100, 150, ... m.
    ``deployment_cells``: ``[N, 3]`` lattice cells ``(x, y, level)`` of the ``fixed`` deployment
    (checked against the lattice by the env).
    """
    unknown = sorted(set(overrides) - set(PHYSICAL_DEFAULTS))
    if unknown:
        raise ConfigError(
            f"unknown environment parameter(s) {', '.join(unknown)}; expected some of "
            f"{', '.join(sorted(PHYSICAL_DEFAULTS))}"
        )
    p = dict(PHYSICAL_DEFAULTS)
    if los_preset is not None:
        if los_preset not in channel.AL_HOURANI_PRESETS:
            raise ConfigError(
                f"los_preset: expected one of {', '.join(channel.AL_HOURANI_PRESETS)}; got {los_preset!r}"
            )
        pre = channel.AL_HOURANI_PRESETS[los_preset]
        p.update(ah_a=pre.a, ah_b=pre.b, mu_los_db=pre.eta_los_db, mu_nlos_db=pre.eta_nlos_db)
    p.update(overrides)
    for key, value in p.items():
        _check_float(key, value, positive=key in _POSITIVE, nonneg=key in _NONNEG)
    if p["vehicle_height_m"] >= p["bs_height_m"]:
        raise ConfigError("vehicle_height_m: must be below bs_height_m")
    if altitudes_m is None:
        altitudes_m = tuple(50.0 * (i + 1) for i in range(num_altitudes))
    if len(altitudes_m) != num_altitudes:
        raise ConfigError(
            f"altitudes_m: expected {num_altitudes} levels (EnvConfig.num_altitudes), got {len(altitudes_m)}"
        )
    for i, h in enumerate(altitudes_m):
        _check_float(f"altitudes_m[{i}]", h, positive=True)
    if list(altitudes_m) != sorted(altitudes_m):
        raise ConfigError(f"altitudes_m: expected increasing levels, got {list(altitudes_m)}")
    area = np.asarray(trace.area, np.float64)
    if bs_position_m is None:
        bs_position_m = tuple(np.asarray(trace.bs_position, np.float64))
    if len(bs_position_m) != 2:
        raise ConfigError(f"bs_position_m: expected (x, y) in metres, got {bs_position_m!r}")
    for i, v in enumerate(bs_position_m):
        _check_float(f"bs_position_m[{i}]", v)
        if not 0.0 <= float(v) <= float(area[i]):
            raise ConfigError(f"bs_position_m[{i}]: {v} m lies outside the area [0, {area[i]}] m")
    f32 = lambda x: jnp.asarray(x, jnp.float32)  # noqa: E731
    trace_dev = trace.replace(**{k: jnp.asarray(v) for k, v in trace.arrays().items()})
    return EnvParams(
        trace=trace_dev,
        bs_position_m=f32(bs_position_m),
        bs_height_m=f32(p["bs_height_m"]),
        vehicle_height_m=f32(p["vehicle_height_m"]),
        bs_power_w=f32(p["bs_power_w"]),
        bs_bandwidth_hz=f32(p["bs_bandwidth_hz"]),
        bs_subchannels=f32(p["bs_subchannels"]),
        bs_noise_psd_w_hz=f32(channel.noise_psd_w_per_hz(p["bs_noise_figure_db"], p["noise_psd_dbm_hz"])),
        shadowing_sigma_db=f32(p["shadowing_sigma_db"]),
        uav_power_w=f32(p["uav_power_w"]),
        uav_bandwidth_hz=f32(p["uav_bandwidth_hz"]),
        uav_noise_psd_w_hz=f32(channel.noise_psd_w_per_hz(p["uav_noise_figure_db"], p["noise_psd_dbm_hz"])),
        carrier_hz=f32(p["carrier_hz"]),
        pathloss_exponent=f32(p["pathloss_exponent"]),
        mu_los=f32(channel.db_to_linear(p["mu_los_db"])),
        mu_nlos=f32(channel.db_to_linear(p["mu_nlos_db"])),
        liu_b1=f32(p["liu_b1"]),
        liu_b2=f32(p["liu_b2"]),
        liu_zeta_deg=f32(p["liu_zeta_deg"]),
        ah_a=f32(p["ah_a"]),
        ah_b=f32(p["ah_b"]),
        snr_threshold=f32(channel.db_to_linear(p["snr_threshold_db"])),
        coverage_radius_m=f32(p["coverage_radius_m"]),
        altitudes_m=f32(altitudes_m),
        mos_rtt_s=f32(p["mos_rtt_s"]),
        mos_file_size_bit=f32(p["mos_file_size_bit"]),
        mos_mss_bit=f32(p["mos_mss_bit"]),
        mos_c1=f32(p["mos_c1"]),
        mos_c2=f32(p["mos_c2"]),
        poor_mos=f32(p["poor_mos"]),
        shortage_density=f32(p["shortage_density"]),
        reward_tolerance=f32(p["reward_tolerance"]),
        reward_up=f32(p["reward_up"]),
        reward_flat=f32(p["reward_flat"]),
        reward_down=f32(p["reward_down"]),
        monitoring_beta=f32(p["monitoring_beta"]),
        monitoring_r_max=f32(p["monitoring_r_max"]),
        deployment_cells=_deployment_cells(deployment_cells),
    )


def _deployment_cells(cells: Any) -> Any:
    """``[N, 3]`` int32 (``[0, 3]`` for None), or ConfigError naming what is wrong."""
    if cells is None:
        return jnp.zeros((0, 3), jnp.int32)
    try:
        arr = np.asarray(cells)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"deployment_cells: expected [N, 3] integer lattice cells, got {cells!r}") from exc
    if arr.ndim != 2 or arr.shape[-1] != 3 or arr.dtype.kind not in "iu" and not (
        arr.dtype.kind == "f" and np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))
    ):
        raise ConfigError(
            f"deployment_cells: expected [N, 3] integer lattice cells (x, y, altitude level), got an array of "
            f"shape {list(arr.shape)} and dtype {arr.dtype}"
        )
    if arr.size and arr.min() < 0:
        raise ConfigError(f"deployment_cells: lattice indices must be >= 0, got {arr.tolist()}")
    return jnp.asarray(arr, jnp.int32)
