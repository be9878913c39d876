"""Uneven traffic demand: randomTrips with hotspot edge weights that change over time.

The model (docs/model.md, System and geometry) needs traffic that is uneven in space and time. The recorded hour
is split into ``periods`` equal parts (the warm-up belongs to the first); in each
part, origins and destinations are drawn by ``randomTrips.py --weights-prefix``
with edge weights

    w_e = length_e * (base + sum_h strength_h[p] * exp(-|mid_e - c_h|^2 / (2 sigma_h^2)))

(``mid_e`` the edge's midpoint, ``c_h``/``sigma_h`` a hotspot's centre/width). The
trips of all parts are merged and sorted by departure time. Hotspot centres and
widths are given as fractions of the network's bounding box, so one plan fits
any network; the resolved plan (metres, area coordinates) is stored in the trace
metadata.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces.network import NetInfo
from jaxmec.traces.sumo_tools import run_tool

#: Extra attributes of every generated trip (insert on the best lane at full speed).
TRIP_ATTRIBUTES: str = 'departLane="best" departSpeed="max"'


@dataclass(frozen=True)
class Hotspot:
    """One Gaussian bump of trip origins/destinations.

    ``centre`` (fractions of the network bbox, 0..1), ``sigma`` (fraction of the bbox's
    shorter side), ``strength`` (dimensionless, one value per period; the base is 1).
    """

    name: str
    centre: tuple[float, float]
    sigma: float
    strength: tuple[float, ...]


@dataclass(frozen=True)
class HotspotPlan:
    """Hotspots and how their strength changes over ``periods`` equal parts of the hour."""

    periods: int
    base: float
    hotspots: tuple[Hotspot, ...]

    def validate(self) -> None:
        if self.periods < 1:
            raise ConfigError(f"hotspot plan: periods must be >= 1, got {self.periods}")
        for h in self.hotspots:
            if len(h.strength) != self.periods:
                raise ConfigError(
                    f"hotspot plan: hotspot '{h.name}' has {len(h.strength)} strengths, "
                    f"expected one per period ({self.periods})"
                )


#: The default plan: three hotspots that rise and fade over four 15-min periods.
DEFAULT_PLAN = HotspotPlan(
    periods=4,
    base=1.0,
    hotspots=(
        Hotspot("west", (0.25, 0.70), 0.12, (30.0, 12.0, 3.0, 0.0)),
        Hotspot("east", (0.72, 0.30), 0.12, (3.0, 25.0, 30.0, 6.0)),
        Hotspot("north", (0.62, 0.82), 0.10, (0.0, 3.0, 15.0, 35.0)),
    ),
)

#: No hotspots: uniform (length-weighted) origins and destinations.
UNIFORM_PLAN = HotspotPlan(periods=1, base=1.0, hotspots=())


def edge_weights(net: NetInfo, plan: HotspotPlan, period: int) -> np.ndarray:
    """Trip origin/destination weights ``[Ed]`` of ``net.edge_ids`` in one period."""
    x0, y0, x1, y1 = net.bbox
    lo, span = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
    side = float(max(min(span), 1.0))
    w = np.full(len(net.edge_ids), plan.base)
    for h in plan.hotspots:
        c = lo + np.asarray(h.centre) * span
        d2 = ((net.edge_mid - c) ** 2).sum(axis=1)
        w = w + h.strength[period] * np.exp(-d2 / (2.0 * (h.sigma * side) ** 2))
    return w * net.edge_length


def resolved_plan(
    net: NetInfo, plan: HotspotPlan, origin: np.ndarray, period_bounds: list[tuple[float, float]]
) -> dict[str, Any]:
    """The plan as JSON-able metadata with centres/sigmas in metres (area coordinates)."""
    x0, y0, x1, y1 = net.bbox
    lo, span = np.array([x0, y0]), np.array([x1 - x0, y1 - y0])
    side = float(max(min(span), 1.0))
    out: dict[str, Any] = asdict(plan)
    out["period_bounds_s"] = [[float(a), float(b)] for a, b in period_bounds]
    out["weight_formula"] = "length_e * (base + sum_h strength_h[p] * exp(-d^2 / (2 sigma_h^2)))"
    for h, hd in zip(plan.hotspots, out["hotspots"], strict=True):
        c = lo + np.asarray(h.centre) * span - origin
        hd["centre_m"] = [round(float(c[0]), 2), round(float(c[1]), 2)]
        hd["sigma_m"] = round(h.sigma * side, 2)
    return out


def period_bounds(plan: HotspotPlan, warmup_s: float, duration_s: float) -> list[tuple[float, float]]:
    """Simulation-time ``[begin, end)`` of each period; the warm-up belongs to period 0."""
    edges = [warmup_s + duration_s * p / plan.periods for p in range(plan.periods + 1)]
    edges[0] = 0.0
    return list(zip(edges[:-1], edges[1:], strict=True))


def _write_weights(path_prefix: Path, net: NetInfo, w: np.ndarray, begin: float, end: float) -> None:
    lines = ["<edgedata>", f'    <interval id="w" begin="{begin:g}" end="{end:g}">']
    lines += [f'        <edge id="{e}" value="{v:.6g}"/>' for e, v in zip(net.edge_ids, w, strict=True) if v > 0]
    lines += ["    </interval>", "</edgedata>", ""]
    text = "\n".join(lines)
    for suffix in (".src.xml", ".dst.xml"):
        Path(str(path_prefix) + suffix).write_text(text)


def generate_trips(
    net: NetInfo,
    workdir: Path,
    out: Path,
    plan: HotspotPlan,
    seed: int,
    insertion_period_s: float,
    warmup_s: float,
    duration_s: float,
    extra: tuple[str, ...] = (),
) -> dict[str, Any]:
    """Write ``out`` (a SUMO routes file of trips sorted by depart) for one seed.

    randomTrips runs once per period with its own weight files and seed
    ``1000 * seed + period``; ``--validate`` drops trips that cannot be routed;
    ``extra`` randomTrips options (the gridlock measures) come last.
    Returns statistics (trips per period) for the metadata.
    """
    plan.validate()
    if insertion_period_s <= 0:
        raise ConfigError(f"insertion period must be > 0 s, got {insertion_period_s}")
    bounds = period_bounds(plan, warmup_s, duration_s)
    trip_files = [workdir / f"trips_s{seed}_p{p}.xml" for p in range(len(bounds))]
    calls = []
    for p, (begin, end) in enumerate(bounds):
        prefix = workdir / f"weights_s{seed}_p{p}"
        _write_weights(prefix, net, edge_weights(net, plan, p), begin, end)
        calls.append(_randomtrips_args(net, trip_files[p], prefix, begin, end, insertion_period_s, seed, p, extra))
    # the periods are independent: run them concurrently (outputs do not depend on order)
    with ThreadPoolExecutor(max_workers=min(len(calls), os.cpu_count() or 1)) as pool:
        list(pool.map(lambda a: run_tool("randomTrips.py", a, cwd=workdir), calls))
    return _merge_trips(trip_files, out)


def _randomtrips_args(
    net: NetInfo,
    trip_file: Path,
    prefix: Path,
    begin: float,
    end: float,
    insertion_period_s: float,
    seed: int,
    p: int,
    extra: tuple[str, ...],
) -> list[str]:
    """randomTrips' arguments for period ``p`` of ``seed``: its weight files, time span and seed."""
    return [
        "-n",
        str(net.path),
        "-o",
        str(trip_file),
        # --validate routes through duarouter; give every call its own route file
        # (the default, ./routes.rou.xml, would be shared by the concurrent calls)
        "-r",
        str(trip_file.with_suffix(".rou.xml")),
        "--weights-prefix",
        str(prefix),
        "-b",
        f"{begin:g}",
        "-e",
        f"{end:g}",
        "-p",
        f"{insertion_period_s:g}",
        "--seed",
        str(1000 * seed + p),
        "--prefix",
        f"p{p}_",
        "--trip-attributes",
        TRIP_ATTRIBUTES,
        "--validate",
        *extra,
    ]


def _merge_trips(trip_files: list[Path], out: Path) -> dict[str, Any]:
    """Write the periods' trips to ``out``, sorted by depart (ties by period, then file order), with their
    vehicle types once; the statistics."""
    vtypes: dict[str, ET.Element] = {}
    trips: list[tuple[float, int, ET.Element]] = []
    per_period = []
    for p, trip_file in enumerate(trip_files):
        try:
            root = ET.parse(trip_file).getroot()
        except (ET.ParseError, OSError) as exc:
            raise TraceError(f"randomTrips output {trip_file} is unreadable: {exc}") from exc
        n = 0
        for i, el in enumerate(root):
            if el.tag == "vType":
                vtypes.setdefault(el.get("id", ""), el)
            elif el.tag in ("trip", "vehicle"):
                trips.append((float(el.get("depart", 0.0)), p * 10_000_000 + i, el))
                n += 1
        per_period.append(n)
    trips.sort(key=lambda t: (t[0], t[1]))
    root = ET.Element("routes")
    root.extend(vtypes.values())
    root.extend(el for _, _, el in trips)
    ET.indent(root)
    ET.ElementTree(root).write(out, encoding="unicode", xml_declaration=True)
    return {"trips_per_period": per_period, "trips": len(trips)}
