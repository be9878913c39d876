"""Static configuration of the environment: shapes, branches and the action sets.

`EnvConfig` holds everything that fixes a shape or a branch of the compiled step
(agent count, lattice, raster and window sizes, action set, reward and activation modes,
model choices). It is a frozen, hashable `Validated` dataclass:
a bad value raises `ConfigError` naming the field at construction.
The dynamic, vmappable parameters (powers, thresholds, the trace) are
`jaxmec.sim.params.EnvParams`.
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
"""The action sets of ``EnvConfig.action_set``: name -> ``[A, 3]`` int32 rows of ``(dx, dy, dh)`` lattice steps;
row 0 is always ``stay``. A move that would leave the lattice is masked (``Observation.action_mask``)."""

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
#: ``area``: the lattice and raster divide each map's area into fixed counts, the positions are fractions of its
#: sides (the paper's set-up); ``metric``: cells of fixed metres, padded to the largest map, an egocentric
#: observation (docs/model.md, Observation frames).
FRAMES = ("area", "metric")


@dataclasses.dataclass(frozen=True)
class EnvConfig(Validated):
    """Static environment configuration: everything that fixes a shape or a branch of the compiled step.

    Frozen and hashable (a static argument of ``jax.jit``); a bad value raises
    `ConfigError` naming the field. The model behind each field is stated in
    docs/model.md.
    """

    num_uavs: int = setting(5, lo=1, hi=64)
    """``N``, the number of UAV agents (1..64)."""
    lattice_xy: tuple[int, int] = setting((10, 10), lo=1, hi=1024)
    """``(G_x, G_y)``, the horizontal lattice cells the UAVs move on, spread evenly over the trace's area."""
    num_altitudes: int = setting(4, lo=1, hi=64)
    """``G_h``, the altitude levels of the lattice (their heights are ``EnvParams.altitudes_m``)."""
    frame: str = setting("area", choices=FRAMES)
    """What the lattice and the observation are measured in (`FRAMES`). ``area`` (the default, the paper's):
    the lattice is ``lattice_xy`` cells and the raster ``raster_size`` cells over each map's own area, the
    global map covers the area, and the position features are fractions of its sides. ``metric``: lattice
    cells of ``cell_m`` metres (the env derives ``lattice_xy`` from its maps: the largest map's cells, each
    map's own cells centred on it, moves off a map masked), a raster of ``raster_per_cell`` cells per lattice
    cell, an egocentric global map and the BS as a vector from the UAV: nothing an agent sees depends on the
    map's size, shape or place, so one policy runs on any map (docs/model.md, Observation frames)."""
    cell_m: float = setting(100.0, lo=1.0)
    """``frame="metric"``: the side of a lattice cell (m)."""
    raster_per_cell: int = setting(2, lo=1, hi=64)
    """``frame="metric"``: raster cells per lattice cell side (the raster cell is ``cell_m / raster_per_cell``)."""
    global_pool: int = setting(4, lo=1, hi=64)
    """``frame="metric"``: raster cells per side of a global-map cell (the egocentric global map is
    ``global_size x global_size`` such cells centred on the UAV)."""
    initial_altitude_m: float = setting(100.0, lo=0.0, lo_open=True)
    """Height (m) whose nearest altitude level every deployment starts the UAVs at."""
    action_set: str = setting("planar9", choices=tuple(ACTION_SETS))
    """The moves of one slot (`ACTION_SETS`; action 0 is always ``stay``): ``planar9`` (stay and the 8
    compass moves at a fixed altitude, the paper's trajectory problem), ``cube9`` (stay and the 8 cube corners),
    ``axis7`` (stay, +-x, +-y, +-h; Liu et al.) or ``full27`` (stay and all 26 neighbours)."""
    deployment: str = setting("margin", choices=DEPLOYMENTS)
    """Initial UAV placement at reset: ``margin`` (the paper's: spread over the lattice's boundary cells,
    farthest from the BS first), ``random`` (uniform horizontal cells), ``kmeans`` (k-means centres of the start
    frame's vehicles, snapped to the lattice), ``fixed`` or ``qlearning`` (both start from
    ``EnvParams.deployment_cells``; ``qlearning`` has them filled by the Q-learning deployment search)."""
    raster_size: int = setting(20, lo=1, hi=4096)
    """``R``: the observation's fine raster is ``R x R`` cells over the area."""
    window_size: int = setting(11, lo=1, hi=4096, odd=True)
    """``L`` (odd): each UAV's local observation is the ``L x L`` raster window centred on it (at most
    ``2 R - 1``)."""
    global_size: int = setting(5, lo=1, hi=4096)
    """``G``: the low-resolution global map is ``G x G`` cells, the raster average-pooled (``R`` a multiple of
    ``G``)."""
    episode_slots: int = setting(100, lo=1, hi=1_000_000)
    """``T``, the slots of one episode (then it is truncated and reset)."""
    reward: str = setting("mos", choices=REWARDS)
    """The reward: ``mos`` (the mean MOS over the present vehicles, dense), ``paper`` (the paper's Eq. 12:
    ``EnvParams.reward_up`` / ``reward_flat`` / ``reward_down`` by the sign of the change of the total MOS) or
    ``monitoring`` (persistent monitoring: minus the mean penalty of the raster cells no UAV covers)."""
    credit: str = setting("team", choices=CREDITS)
    """``team`` (every agent gets the team reward, a scalar) or ``difference`` (agent ``i`` gets the team reward
    minus the team reward with UAV ``i`` removed, its marginal contribution; the reward is then ``[N]``)."""
    activation: str = setting("always", choices=ACTIVATIONS)
    """``always`` (every UAV serves) or ``shortage`` (only the first ``min(N, short blocks)`` UAVs serve, a block
    being short when its vehicle density exceeds ``EnvParams.shortage_density``)."""
    los_model: str = setting("liu", choices=LOS_MODELS)
    """The UAV -> vehicle channel: ``liu`` (the paper's Eq. 4 with Liu et al.'s linear mean gain),
    ``al-hourani`` (Al-Hourani et al. 2014: S-curve LoS probability, mean path loss averaged in dB) or
    ``3gpp-uma`` / ``3gpp-umi`` / ``3gpp-rma`` (3GPP TR 36.777 Annex B with the UAV as the aerial UE; heights
    clamped to the TR's range)."""
    bs_model: str = setting("psd", choices=BS_MODELS)
    """The BS -> vehicle rate: ``psd`` (constant power spectral density, the bandwidth shared equally among the
    BS's users) or ``paper`` (the paper's Eq. 2 with ``EnvParams.bs_subchannels`` sub-channels)."""
    association: str = setting("max-snr", choices=ASSOCIATIONS)
    """How a vehicle picks its access point: ``max-snr`` (the BS or an eligible UAV, whichever has the highest
    SNR at or above ``EnvParams.snr_threshold``)."""
    observe_others: bool = True
    """Whether the other UAVs appear in each agent's observation (the default). ``False`` is the
    partial-observation mode: no other-UAV channels, and the global map only within
    ``EnvParams.sensing_range_m`` of the agent (the GAT's messages are then the only news of the others)."""
    shadowing: bool = False
    """Draw log-normal shadowing (``EnvParams.shadowing_sigma_db``) on the BS link every slot."""
    monitoring_density_weight: bool = False
    """``reward="monitoring"``: weight each raster cell's penalty by its vehicle count over the mean count."""
    fleet_sizes: tuple[int, ...] = setting((), lo=1, hi=64)
    """Fleet sizes drawn per episode (uniformly, at reset). Empty (the default): every episode flies all
    ``num_uavs``. Otherwise ``num_uavs`` must be their maximum; an episode of ``n`` UAVs flies agents
    ``0..n-1`` and the others are *absent*: they serve no one, appear in no observation, have no legal move
    (an all-False ``action_mask`` row) and are masked out of the GAT and the learners' losses."""
    failures: str = "none"
    """UAV failures during an episode: ``none``, ``slot:K`` (one UAV, drawn uniformly among the flying
    ones, fails at slot ``K``, ``1 <= K < episode_slots``: slot ``K`` is the first played without it) or
    ``rate:P`` (every flying UAV fails independently with probability ``P`` in each slot, ``0 < P < 1``).
    A failed UAV is absent from then on (as in ``fleet_sizes``); the episode's reset brings the whole fleet
    back."""

    def check(self) -> None:
        self._check_fleet()
        if self.frame == "metric":
            self._check_metric()
            return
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

    def _check_metric(self) -> None:
        if self.reward == "monitoring":
            raise ConfigError(
                "reward: 'monitoring' scores the cells of the area frame's raster; use frame='area' with it"
            )
        if self.global_size % 2 == 0:
            raise ConfigError(
                f"global_size: frame='metric' centres the global map on the UAV, so it needs an odd size, "
                f"got {self.global_size}"
            )

    def _check_fleet(self) -> None:
        cells = self.lattice_xy[0] * self.lattice_xy[1]
        if self.num_uavs > cells:
            raise ConfigError(
                f"num_uavs: {self.num_uavs} UAVs do not fit the {self.lattice_xy[0]} x {self.lattice_xy[1]} lattice "
                f"({cells} horizontal cells, at most one UAV each at deployment); use fewer UAVs or a finer lattice_xy"
            )
        sizes = self.fleet_sizes
        if sizes:
            if len(set(sizes)) != len(sizes):
                raise ConfigError(f"fleet_sizes: {list(sizes)} lists a fleet size twice")
            if max(sizes) != self.num_uavs:
                raise ConfigError(
                    f"fleet_sizes: the largest fleet size ({max(sizes)}) must equal num_uavs ({self.num_uavs}), "
                    "the agents every episode is padded to"
                )
        failure_spec(self.failures, self.episode_slots)

    @property
    def masks_agents(self) -> bool:
        """Whether some agents can be absent (``fleet_sizes`` or ``failures`` set): the env then tracks
        ``EnvState.alive`` and the learners mask absent agents out of their losses."""
        return bool(self.fleet_sizes) or self.failures != "none"

    @property
    def num_actions(self) -> int:
        """A, the size of the action set."""
        return int(ACTION_SETS[self.action_set].shape[0])

    @property
    def lattice(self) -> tuple[int, int, int]:
        """``(G_x, G_y, G_h)``."""
        return (*self.lattice_xy, self.num_altitudes)


def failure_spec(spec: str, episode_slots: int) -> tuple[str, float]:
    """Parse ``EnvConfig.failures``: ``("none", 0)``, ``("slot", K)`` or ``("rate", P)``.

    Raises `ConfigError` naming the field for anything else, a slot outside ``1..episode_slots - 1`` or a
    rate outside ``(0, 1)``.
    """
    if spec == "none":
        return "none", 0.0
    kind, sep, value = str(spec).partition(":")
    if not sep or kind not in ("slot", "rate"):
        raise ConfigError(f"failures: expected 'none', 'slot:K' or 'rate:P', got {spec!r}")
    try:
        number = int(value) if kind == "slot" else float(value)
    except ValueError:
        what = "an integer slot" if kind == "slot" else "a probability"
        raise ConfigError(f"failures: {spec!r}: expected {what} after '{kind}:', got {value!r}") from None
    if kind == "slot" and not 1 <= number < episode_slots:
        raise ConfigError(
            f"failures: slot {number} lies outside the episode: a failure slot must be in 1..{episode_slots - 1} "
            f"(episode_slots = {episode_slots})"
        )
    if kind == "rate" and not 0.0 < number < 1.0:
        raise ConfigError(f"failures: rate {number} must lie strictly between 0 and 1 (a probability per UAV-slot)")
    return kind, float(number)
