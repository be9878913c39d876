"""Procedural road networks: a :class:`Recipe` per family, drawn from a seeded RNG, written as a SUMO network.

Five families (:data:`FAMILIES`), of two kinds:

* ``grid``, ``spider``, ``random``: SUMO's own ``netgenerate`` (``--grid``, ``--spider``, ``--rand``) with
  the drawn sizes, spacings, lanes, speed and junction control;
* ``corridor`` (an arterial with side streets and a few back streets) and ``motorway`` (two carriageways with
  interchanges: off- and on-ramps to local roads, an overpass between the two sides): long, thin maps with few
  crossings, written as SUMO plain XML (nodes and edges) and built with ``netconvert``.

What varies (:func:`draw_recipe`; the ranges are the ``*_RANGES`` tables below): the network's size and
shape, lanes and speeds, the junction control (:data:`CONTROLS`: traffic lights with a static, actuated or
delay-based programme and a cycle time, or priority junctions), the traffic density (``vehicles_fraction`` of
the bank's slots) and the BS's place (``bs_fraction`` of the area). Every draw is a pure function of the RNG,
so a seed gives the same recipe and the same network (SUMO's own ``--seed`` comes from the recipe).
"""

from __future__ import annotations

import dataclasses
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.traces.sumo_tools import run_tool

#: The network families of ``jaxmec traces generate``, in their default order.
FAMILIES: tuple[str, ...] = ("grid", "spider", "random", "corridor", "motorway")
#: Junction control: ``(junction type, traffic-light programme or None)``, drawn uniformly.
CONTROLS: tuple[tuple[str, str | None], ...] = (
    ("traffic_light", "static"),
    ("traffic_light", "actuated"),
    ("traffic_light", "delay_based"),
    ("priority", None),
)
#: Ranges shared by every family: the target mean vehicles as a fraction of the bank's slots (the hotspot demand's
#: peaks lie about a third above its mean, so they stay below the slots), the BS's place as a fraction of the
#: area's sides, and the traffic lights' cycle time (s).
COMMON_RANGES: dict[str, tuple[float, float]] = {
    "vehicles_fraction": (0.3, 0.6),
    "bs_fraction": (0.3, 0.7),
    "cycle_s": (60.0, 120.0),
}
#: Speeds drawn for urban roads (m/s: 40, 50, 60 km/h) and for motorways (100, 110, 120 km/h).
URBAN_SPEEDS_MPS: tuple[float, ...] = (11.11, 13.89, 16.67)
MOTORWAY_SPEEDS_MPS: tuple[float, ...] = (27.78, 30.56, 33.33)
#: Integer ranges (inclusive) and float ranges of each family's shape.
SHAPE_RANGES: dict[str, dict[str, tuple[float, float]]] = {
    "grid": {"x_junctions": (4, 10), "y_junctions": (4, 10), "spacing_m": (80.0, 180.0), "lanes": (1, 2)},
    "spider": {"arms": (4, 9), "circles": (3, 6), "radius_m": (80.0, 180.0), "lanes": (1, 2)},
    "random": {"iterations": (30, 70), "bidi_probability": (0.6, 1.0), "max_distance_m": (150.0, 250.0)},
    "corridor": {"length_m": (1200.0, 2500.0), "crossing_m": (150.0, 400.0), "side_m": (100.0, 300.0)},
    "motorway": {"length_m": (1500.0, 3000.0), "interchange_m": (600.0, 1200.0), "lanes": (2, 3)},
}
#: A plain-XML edge: ``(id, from node, to node, lanes, speed m/s)``.
Edge = tuple[str, str, str, int, float]
#: Keys of :data:`SHAPE_RANGES` drawn as integers.
INTEGER_KEYS: frozenset[str] = frozenset({"x_junctions", "y_junctions", "lanes", "arms", "circles", "iterations"})


@dataclasses.dataclass(frozen=True)
class Recipe:
    """One procedural map: its family, shape and traffic (everything :func:`write_network` and the build need).

    Attributes:
      family: one of :data:`FAMILIES`.
      shape: the family's drawn shape (:data:`SHAPE_RANGES` keys, plus ``speed_mps``).
      junction_type: ``traffic_light`` or ``priority`` (a motorway's are always ``priority``).
      tls_type: the traffic lights' programme (``static``, ``actuated``, ``delay_based``) or None.
      cycle_s: the traffic lights' cycle time (s).
      vehicles_fraction: the target mean vehicles in the area, as a fraction of the bank's slots.
      bs_fraction: the BS's place as fractions ``(x, y)`` of the area's sides.
      sumo_seed: the ``--seed`` given to netgenerate.
    """

    family: str
    shape: dict[str, float]
    junction_type: str
    tls_type: str | None
    cycle_s: float
    vehicles_fraction: float
    bs_fraction: tuple[float, float]
    sumo_seed: int

    def to_json(self) -> dict[str, Any]:
        """JSON-ready dict (stored in the bank's ``meta.generator.recipe``)."""
        return dataclasses.asdict(self)


def _uniform(rng: np.random.Generator, key: str, lo: float, hi: float) -> float:
    if key in INTEGER_KEYS:
        return int(rng.integers(int(lo), int(hi) + 1))
    return round(float(rng.uniform(lo, hi)), 1)


def draw_recipe(family: str, rng: np.random.Generator) -> Recipe:
    """A :class:`Recipe` of ``family`` drawn from ``rng`` (the draws' order is fixed, so a seed gives one recipe)."""
    shape: dict[str, float] = {k: _uniform(rng, k, lo, hi) for k, (lo, hi) in SHAPE_RANGES[family].items()}
    speeds = MOTORWAY_SPEEDS_MPS if family == "motorway" else URBAN_SPEEDS_MPS
    shape["speed_mps"] = float(speeds[int(rng.integers(len(speeds)))])
    junction_type, tls_type = CONTROLS[int(rng.integers(len(CONTROLS)))]
    if family == "motorway":  # merges and overpasses; its local junctions stay priority junctions
        junction_type, tls_type = "priority", None
    cycle = round(float(rng.uniform(*COMMON_RANGES["cycle_s"])), 0)
    vehicles = round(float(rng.uniform(*COMMON_RANGES["vehicles_fraction"])), 3)
    bs = tuple(round(float(v), 3) for v in rng.uniform(*COMMON_RANGES["bs_fraction"], size=2))
    return Recipe(family, shape, junction_type, tls_type, cycle, vehicles, (bs[0], bs[1]), int(rng.integers(1 << 30)))


def control_args(recipe: Recipe) -> list[str]:
    """The junction-control options of netgenerate / netconvert for ``recipe``."""
    args = ["--default-junction-type", recipe.junction_type]
    if recipe.tls_type is not None:
        args += ["--tls.default-type", recipe.tls_type, "--tls.cycle.time", f"{recipe.cycle_s:g}"]
    return args


def netgenerate_args(recipe: Recipe) -> list[str]:
    """The ``netgenerate`` arguments of a ``grid``, ``spider`` or ``random`` recipe (without the output)."""
    s = recipe.shape
    if recipe.family == "grid":
        shape = ["--grid", "--grid.x-number", str(s["x_junctions"]), "--grid.y-number", str(s["y_junctions"])]
        shape += ["--grid.length", f"{s['spacing_m']:g}"]
    elif recipe.family == "spider":
        shape = ["--spider", "--spider.arm-number", str(s["arms"]), "--spider.circle-number", str(s["circles"])]
        shape += ["--spider.space-radius", f"{s['radius_m']:g}"]
        if s["arms"] >= 7:  # netgenerate's advice: many arms crowd the centre
            shape.append("--spider.omit-center")
    elif recipe.family == "random":
        shape = ["--rand", "--rand.iterations", str(s["iterations"])]
        shape += ["--rand.bidi-probability", f"{s['bidi_probability']:g}"]
        shape += ["--rand.max-distance", f"{s['max_distance_m']:g}", "--rand.min-distance", "80"]
    else:
        raise ValueError(f"netgenerate_args: {recipe.family!r} is not a netgenerate family")
    lanes = int(s.get("lanes", 1))
    common = ["--default.lanenumber", str(lanes), "--default.speed", f"{s['speed_mps']:g}"]
    common += ["--no-turnarounds", "true", "--no-turnarounds.except-deadend", "true"]
    return [*shape, *common, *control_args(recipe), "--seed", str(recipe.sumo_seed)]


def _corridor(recipe: Recipe) -> tuple[list[tuple[str, float, float, str]], list[Edge]]:
    """Nodes ``(id, x, y, type)`` and edges ``(id, from, to, lanes, speed)`` of a corridor: a two-way arterial of
    2 lanes per direction with a crossing every ``crossing_m``, side streets of ``side_m`` north and south of each
    crossing, and a back street joining every other pair of northern side streets."""
    s = recipe.shape
    count = max(2, int(round(s["length_m"] / s["crossing_m"])) + 1)
    xs = np.linspace(0.0, s["length_m"], count)
    jt = recipe.junction_type
    nodes = [(f"a{i}", float(x), 0.0, jt) for i, x in enumerate(xs)]
    edges: list[Edge] = []
    for i in range(count - 1):
        edges += _two_way(f"a{i}", f"a{i + 1}", 2, s["speed_mps"])
    side_speed = min(s["speed_mps"], 13.89)
    for i, x in enumerate(xs):
        for tag, y in (("n", s["side_m"]), ("s", -s["side_m"])):
            nodes.append((f"{tag}{i}", float(x), float(y), "priority"))
            edges += _two_way(f"a{i}", f"{tag}{i}", 1, side_speed)
        if i % 2 == 1:
            edges += _two_way(f"n{i - 1}", f"n{i}", 1, side_speed)
    return nodes, edges


#: The nodes of a motorway interchange: ``(tag, dx, y)`` from its centre ``x`` (m): the local nodes 300 m off the
#: motorway, the feeders' far ends, and the ramps' ends on the carriageways (``A`` at +10 m, ``B`` at -10 m).
INTERCHANGE_NODES: tuple[tuple[str, float, float], ...] = (
    ("N", 0.0, 300.0),
    ("S", 0.0, -300.0),
    ("FN", 0.0, 600.0),
    ("FS", 0.0, -600.0),
    ("Aoff", -150.0, 10.0),
    ("Aon", 150.0, 10.0),
    ("Boff", 150.0, -10.0),
    ("Bon", -150.0, -10.0),
)


def _interchange(i: int, x: float) -> tuple[list[tuple[str, float, float, str]], list[Edge]]:
    """Interchange ``i`` at ``x``: its nodes, ramps (``A`` to the north side, ``B`` to the south), feeders,
    the overpass joining its two local nodes, and the service road to interchange ``i - 1``'s northern node."""
    nodes = [(f"{tag}{i}", float(x + dx), y, "priority") for tag, dx, y in INTERCHANGE_NODES]
    edges = [(f"Aoff{i}_N{i}", f"Aoff{i}", f"N{i}", 1, 16.67), (f"N{i}_Aon{i}", f"N{i}", f"Aon{i}", 1, 16.67)]
    edges += [(f"Boff{i}_S{i}", f"Boff{i}", f"S{i}", 1, 16.67), (f"S{i}_Bon{i}", f"S{i}", f"Bon{i}", 1, 16.67)]
    edges += _two_way(f"N{i}", f"FN{i}", 1, 13.89) + _two_way(f"S{i}", f"FS{i}", 1, 13.89)
    edges += _two_way(f"N{i}", f"S{i}", 1, 13.89)  # the overpass: no node where it crosses the carriageways
    if i:
        edges += _two_way(f"N{i - 1}", f"N{i}", 1, 13.89)
    return nodes, edges


def _motorway(recipe: Recipe) -> tuple[list[tuple[str, float, float, str]], list[Edge]]:
    """Nodes and edges of a motorway: carriageway ``A`` eastbound, ``B`` westbound, joined at both ends, with an
    interchange (:func:`_interchange`) every ``interchange_m``."""
    s = recipe.shape
    length, lanes, v = s["length_m"], int(s["lanes"]), s["speed_mps"]
    count = max(1, int(round(length / s["interchange_m"])) - 1)
    centres = np.linspace(0.0, length, count + 2)[1:-1]
    nodes = [("w", -50.0, 0.0, "priority"), ("e", length + 50.0, 0.0, "priority")]
    edges: list[Edge] = []
    for i, x in enumerate(centres):
        n, e = _interchange(i, float(x))
        nodes += n
        edges += e
    a_chain = ["w", *[n for i in range(count) for n in (f"Aoff{i}", f"Aon{i}")], "e"]
    b_chain = ["e", *[n for i in reversed(range(count)) for n in (f"Boff{i}", f"Bon{i}")], "w"]
    for chain in (a_chain, b_chain):
        edges += [(f"{p}_{q}", p, q, lanes, v) for p, q in zip(chain[:-1], chain[1:], strict=True)]
    return nodes, edges


def _two_way(a: str, b: str, lanes: int, speed: float) -> list[Edge]:
    return [(f"{a}_{b}", a, b, lanes, speed), (f"{b}_{a}", b, a, lanes, speed)]


def _write_plain(nodes: list[Any], edges: list[Any], work: Path) -> tuple[Path, Path]:
    """The plain-XML node and edge files of a network (ids, metres, lanes, m/s)."""
    nod, edg = ET.Element("nodes"), ET.Element("edges")
    for nid, x, y, jtype in nodes:
        ET.SubElement(nod, "node", id=nid, x=f"{x:.2f}", y=f"{y:.2f}", type=jtype)
    for eid, a, b, lanes, speed in edges:
        ET.SubElement(edg, "edge", id=eid, attrib={"from": a, "to": b, "numLanes": str(lanes), "speed": f"{speed:g}"})
    paths = work / "plain.nod.xml", work / "plain.edg.xml"
    for tree, path in zip((nod, edg), paths, strict=True):
        ET.ElementTree(tree).write(path, encoding="utf-8", xml_declaration=True)
    return paths


def write_network(recipe: Recipe, out: Path) -> dict[str, Any]:
    """Write ``recipe``'s SUMO network to ``out`` (``.net.xml``); returns the tool and its arguments (metadata).

    Raises :class:`~jaxmec.errors.SumoError` (the command and the tail of its stderr) when the tool fails."""
    out = Path(out)
    if recipe.family in ("grid", "spider", "random"):
        args = netgenerate_args(recipe)
        run_tool("netgenerate", [*args, "--output-file", str(out)])
        return {"tool": "netgenerate", "args": args}
    nodes, edges = _corridor(recipe) if recipe.family == "corridor" else _motorway(recipe)
    nod, edg = _write_plain(nodes, edges, out.parent)
    args = ["--no-turnarounds", "true", "--no-turnarounds.except-deadend", "true", *control_args(recipe)]
    run_tool("netconvert", ["--node-files", str(nod), "--edge-files", str(edg), *args, "--output-file", str(out)])
    return {"tool": "netconvert", "args": args, "nodes": len(nodes), "edges": len(edges)}
