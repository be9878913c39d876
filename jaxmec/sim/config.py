"""Static configuration of the environment: shapes, branches and the action sets.

:class:`EnvConfig` holds everything that fixes a shape or a branch of the compiled step
(agent count, lattice, raster and window sizes, action set, reward and activation modes,
model choices). It is a frozen, hashable :class:`~jaxmec.validation.Validated` dataclass:
a bad value raises :class:`~jaxmec.errors.ConfigError` naming the field at construction.
The dynamic, vmappable parameters (powers, thresholds, the trace) are
:class:`jaxmec.sim.params.EnvParams`.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from jaxmec.errors import ConfigError
from jaxmec.validation import Validated, setting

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
    "cube9": np.array([(0, 0, 0)] + [(dx, dy, dh) for dx in (-1, 1) for dy in (-1, 1) for dh in (-1, 1)], np.int32),
    # Stay, +-x, +-y, +-h (Liu et al., IEEE TVT 2019).
    "axis7": np.array([(0, 0, 0), (1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)], np.int32),
    # Stay + all 26 neighbours.
    "full27": np.array([(0, 0, 0)] + _NEIGHBOURS, np.int32),
}

#: ``fixed``: the cells in ``EnvParams.deployment_cells``; ``qlearning``: the same field, filled by the
#: Q-learning deployment search (``jaxmec.agents.deployment_search``) when the experiment builds the env.
DEPLOYMENTS = ("margin", "random", "kmeans", "fixed", "qlearning")
#: Deployments that read ``EnvParams.deployment_cells``.
CELL_DEPLOYMENTS = ("fixed", "qlearning")
REWARDS = ("paper", "mos", "monitoring")
#: ``team``: every agent gets the team reward; ``difference``: agent ``i`` gets the team reward minus the
#: team reward recomputed with UAV ``i`` removed (its marginal contribution; the reward gets an agent axis).
CREDITS = ("team", "difference")
ACTIVATIONS = ("always", "shortage")
#: ``liu`` (the paper's Eq. 4, Liu et al.'s linear mean gain), ``al-hourani`` (Al-Hourani et al. 2014, the
#: dB-averaged mean path loss), ``3gpp-uma`` / ``3gpp-umi`` / ``3gpp-rma`` (3GPP TR 36.777 Annex B aerial channel).
LOS_MODELS = ("liu", "al-hourani", "3gpp-uma", "3gpp-umi", "3gpp-rma")
BS_MODELS = ("psd", "paper")
ASSOCIATIONS = ("max-snr",)


@dataclasses.dataclass(frozen=True)
class EnvConfig(Validated):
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
      reward: ``mos`` (mean MOS over present vehicles, dense; the default everywhere),
        ``paper`` (the paper's Eq. 10, sign of the change of total MOS) or ``monitoring``.
      credit: ``team`` (the reward is shared, a scalar) or ``difference`` (per-agent difference rewards:
        the team reward minus the team reward with UAV ``i`` removed; ``[N]``, MODEL.md 6).
      activation: ``always`` (all UAVs serve) or ``shortage`` (the first
        ``min(N, short blocks)`` serve).
      los_model: the UAV -> vehicle channel: ``liu`` (the paper's Eq. 4 with Liu et al.'s linear mean
        gain), ``al-hourani`` (Al-Hourani et al. 2014: S-curve LoS probability, mean path loss averaged
        in dB) or ``3gpp-uma`` / ``3gpp-umi`` / ``3gpp-rma`` (3GPP TR 36.777 Annex B, the UAV as the
        aerial UE; heights clamped to the TR's range). See docs/model.md.
      bs_model: ``psd`` (constant PSD) or ``paper`` (Eq. 2).
      association: ``max-snr``.
      observe_others: the other UAVs appear in the observation (True, MODEL.md 6); False is the
        partial-observation mode: no other-UAV channels, and the global map only within
        ``EnvParams.sensing_range_m`` of the agent (the GAT's messages are then the only news of the others).
      shadowing: draw log-normal shadowing on the BS link every slot.
      monitoring_density_weight: weight the monitoring penalty by vehicle density.
    """

    num_uavs: int = setting(5, lo=1, hi=64)
    lattice_xy: tuple[int, int] = setting((10, 10), lo=1, hi=1024)
    num_altitudes: int = setting(4, lo=1, hi=64)
    initial_altitude_m: float = setting(100.0, lo=0.0, lo_open=True)
    action_set: str = setting("planar9", choices=tuple(ACTION_SETS))
    deployment: str = setting("margin", choices=DEPLOYMENTS)
    raster_size: int = setting(20, lo=1, hi=4096)
    window_size: int = setting(11, lo=1, hi=4096, odd=True)
    global_size: int = setting(5, lo=1, hi=4096)
    episode_slots: int = setting(100, lo=1, hi=1_000_000)
    reward: str = setting("mos", choices=REWARDS)
    credit: str = setting("team", choices=CREDITS)
    activation: str = setting("always", choices=ACTIVATIONS)
    los_model: str = setting("liu", choices=LOS_MODELS)
    bs_model: str = setting("psd", choices=BS_MODELS)
    association: str = setting("max-snr", choices=ASSOCIATIONS)
    observe_others: bool = True
    shadowing: bool = False
    monitoring_density_weight: bool = False

    def check(self) -> None:
        if self.window_size > 2 * self.raster_size - 1:
            raise ConfigError(
                f"window_size: {self.window_size} is larger than 2 * raster_size - 1 = "
                f"{2 * self.raster_size - 1}; the window would see only padding"
            )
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

    @property
    def num_actions(self) -> int:
        """A, the size of the action set."""
        return int(ACTION_SETS[self.action_set].shape[0])

    @property
    def lattice(self) -> tuple[int, int, int]:
        """``(G_x, G_y, G_h)``."""
        return (*self.lattice_xy, self.num_altitudes)
