"""Gridlock measures: SUMO's own means against jams that never clear (``--anti-gridlock``).

On networks the built-in scenarios were not tuned on, hotspot demand easily tips a network
into gridlock: queues spill back round a loop of junctions, nothing moves, SUMO teleports a
vehicle every 300 s and keeps inserting new ones, until every slot is full (docs/traces.md,
"Gridlock measures"). With the measures on, the build adds

* SUMO ``--device.rerouting.probability 1 --device.rerouting.period 120`` with
  ``--device.rerouting.adaptation-interval 10 --device.rerouting.adaptation-steps 18``:
  every vehicle re-plans its route every 2 min on travel times averaged over the last
  3 min (SUMO's "automatic routing"), so traffic flows round a jam instead of into it;
* SUMO ``--max-num-vehicles M`` (the bank's slots): insertion is delayed while ``M``
  vehicles are driving, so a jam cannot be fed beyond what the bank can store (and
  nothing overflows);
* randomTrips ``--min-distance`` of 15% of the network's bounding-box diagonal: no trip
  starts and ends a few hundred metres apart inside a hotspot (those short trips insert and
  remove vehicles on the busiest lanes).

A ``--net`` network is simulated as given. The measures change what is simulated, so they
are recorded in the bank's metadata
(``meta.anti_gridlock``, ``meta.sumo_options``) and in ``meta.config.anti_gridlock``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from jaxmec.traces.network import NetInfo

#: SUMO options of the measures that do not depend on the bank.
SUMO_OPTIONS: tuple[str, ...] = (
    "--device.rerouting.probability",
    "1",
    "--device.rerouting.period",
    "120",
    "--device.rerouting.adaptation-interval",
    "10",
    "--device.rerouting.adaptation-steps",
    "18",
)
#: randomTrips ``--min-distance`` as a fraction of the network's bounding-box diagonal.
MIN_TRIP_DISTANCE_FRACTION: float = 0.15


@dataclass(frozen=True)
class Measures:
    """Extra tool options of one build: ``sumo`` (``--option value`` pairs for
    :func:`jaxmec.traces.simulate.sumo_command`) and ``randomtrips``; empty when off."""

    sumo: tuple[str, ...] = ()
    randomtrips: tuple[str, ...] = ()


def min_trip_distance_m(net: NetInfo) -> float:
    """randomTrips ``--min-distance`` (m) for ``net``: a fraction of its bbox diagonal."""
    x0, y0, x1, y1 = net.bbox
    return round(MIN_TRIP_DISTANCE_FRACTION * math.hypot(x1 - x0, y1 - y0), 1)


def measures(enabled: bool, net: NetInfo, max_slots: int) -> Measures:
    """The :class:`Measures` of a build on ``net`` with ``max_slots`` slots (none if disabled)."""
    if not enabled:
        return Measures()
    return Measures(
        sumo=(*SUMO_OPTIONS, "--max-num-vehicles", str(int(max_slots))),
        randomtrips=("--min-distance", f"{min_trip_distance_m(net):g}"),
    )
