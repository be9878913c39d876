"""Road networks: generate/crop/import them with SUMO tools and read what a trace needs.

Blocks (docs/model.md, System and geometry): a block is one non-internal junction together with every
passenger lane of the edges incident to it (incoming and outgoing) and the
junction's internal lanes. A normal lane touches two junctions and therefore
counts in both blocks. ``block_lane_length`` is the summed length (m) of the
incident normal lanes (internal lanes hold vehicles but add no length). The
build drops junctions whose ``block_lane_length`` is below ``min_block_length_m``
(default 100 m; their lanes still count in the block at their other end).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from jaxmec.errors import SumoError, TraceError
from jaxmec.traces.inputs import open_input, plain_or_gzip
from jaxmec.traces.sumo_tools import run_tool, sumo_home

#: vehicle class whose lanes are kept (roads); sidewalks, tram and rail lanes are not.
VCLASS: str = "passenger"


@dataclass
class NetInfo:
    """What the trace pipeline reads from a ``.net.xml``; coordinates are network metres.

    ``lane_blocks`` maps every passenger lane id (normal and internal) to the block
    indices it counts in; ``edge_mid [Ed, 2]`` / ``edge_length [Ed]`` (m) describe the
    passenger edges trips may use (``edge_ids``); ``segments [E, 2, 2]`` are lane
    centre-line pieces; ``bbox = (xmin, ymin, xmax, ymax)`` covers lanes and junctions.
    """

    path: Path
    block_ids: list[str]
    block_xy: np.ndarray  # [K, 2] m
    block_lane_length: np.ndarray  # [K] m
    lane_blocks: dict[str, tuple[int, ...]]
    edge_ids: list[str]
    edge_mid: np.ndarray  # [Ed, 2] m
    edge_length: np.ndarray  # [Ed] m
    segments: np.ndarray  # [E, 2, 2] m
    lane_mid: np.ndarray  # [L, 2] m (normal passenger lanes)
    lane_length: np.ndarray  # [L] m
    bbox: tuple[float, float, float, float]
    edge_bounds: dict[str, tuple[float, float, float, float]] = field(default_factory=dict)
    stats: dict[str, float] = field(default_factory=dict)


def _allows(lane: ET.Element, vclass: str = VCLASS) -> bool:
    allow = lane.get("allow")
    if allow is not None:
        classes = allow.split()
        return vclass in classes or "all" in classes
    disallow = (lane.get("disallow") or "").split()
    return vclass not in disallow and "all" not in disallow


def _shape(text: str | None) -> np.ndarray:
    if not text:
        return np.zeros((0, 2))
    pts = [tuple(map(float, p.split(",")[:2])) for p in text.split()]
    return np.asarray(pts, dtype=np.float64).reshape(-1, 2)


def _internal_lane_junction(lane_id: str) -> str:
    """``':J_3_0'`` -> ``'J'`` (internal lane ids are ``:<junction>_<link>_<lane>``)."""
    return lane_id[1:].rsplit("_", 2)[0]


def read_net(path: Path) -> NetInfo:
    """Parse a SUMO ``.net.xml`` (plain, gzip or bzip2) into a :class:`NetInfo`.

    Raises TraceError naming the file if it is missing, unreadable, not XML, not a SUMO
    network (root element other than ``<net>``) or has no passenger lanes.
    """
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"network file {path} does not exist")
    junctions: dict[str, tuple[float, float, str, list[str]]] = {}
    normal: list[tuple[str, str, str, str, float, np.ndarray]] = []  # lane, edge, from, to
    internal: list[str] = []
    root_tag = None
    try:
        with open_input(path) as stream:
            for event, el in ET.iterparse(stream, events=("start", "end")):
                if root_tag is None:
                    root_tag = el.tag
                    if root_tag != "net":
                        raise TraceError(
                            f"network file {path} is not a SUMO network: its root element is "
                            f"<{root_tag}>, expected <net>"
                            + ("; give OpenStreetMap data with --osm" if root_tag == "osm" else "")
                        )
                if event == "end":
                    _read_element(el, junctions, normal, internal)
    except ET.ParseError as exc:
        raise TraceError(f"network file {path} is not valid XML: {exc}") from exc
    except (OSError, EOFError) as exc:  # gzip.BadGzipFile, bz2 "Invalid data stream", truncation
        raise TraceError(f"network file {path} is not readable (corrupt or truncated?): {exc}") from exc
    if not normal:
        raise TraceError(f"network file {path} has no lanes that allow '{VCLASS}' vehicles")
    return _net_info(path, junctions, normal, internal)


def _read_element(
    el: ET.Element,
    junctions: dict[str, tuple[float, float, str, list[str]]],
    normal: list[tuple[str, str, str, str, float, np.ndarray]],
    internal: list[str],
) -> None:
    """Collect one finished ``<junction>`` or ``<edge>`` element of a network file."""
    if el.tag == "junction":
        junctions[el.get("id", "")] = (
            float(el.get("x", 0.0)),
            float(el.get("y", 0.0)),
            el.get("type", ""),
            (el.get("intLanes") or "").split(),
        )
        el.clear()
    elif el.tag == "edge":
        eid = el.get("id", "")
        is_internal = el.get("function") == "internal" or eid.startswith(":")
        for lane in el.findall("lane"):
            if not _allows(lane):
                continue
            if is_internal:
                internal.append(lane.get("id", ""))
            elif el.get("function") in (None, "normal"):
                normal.append(
                    (
                        lane.get("id", ""),
                        eid,
                        el.get("from", ""),
                        el.get("to", ""),
                        float(lane.get("length", 0.0)),
                        _shape(lane.get("shape")),
                    )
                )
        el.clear()


def _net_info(
    path: Path,
    junctions: dict[str, tuple[float, float, str, list[str]]],
    normal: list[tuple[str, str, str, str, float, np.ndarray]],
    internal: list[str],
) -> NetInfo:
    """Blocks, edges and geometry of the parsed junctions and passenger lanes."""
    block_ids, length_by_junction, lane_blocks = _blocks(junctions, normal, internal)
    edge_ids, edge_mid, edge_length, edges, segments, lane_mid, lane_len = _edge_geometry(normal)
    pts = np.concatenate([segments.reshape(-1, 2), np.asarray([junctions[j][:2] for j in block_ids]).reshape(-1, 2)])
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return NetInfo(
        path=path,
        block_ids=block_ids,
        block_xy=np.asarray([junctions[j][:2] for j in block_ids], dtype=np.float64),
        block_lane_length=np.asarray([length_by_junction[j] for j in block_ids]),
        lane_blocks=lane_blocks,
        edge_ids=edge_ids,
        edge_mid=edge_mid,
        edge_length=edge_length,
        segments=segments,
        lane_mid=np.asarray(lane_mid),
        lane_length=np.asarray(lane_len),
        bbox=(float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])),
        edge_bounds={
            e: (*np.concatenate(v).min(axis=0).tolist(), *np.concatenate(v).max(axis=0).tolist())
            for e, v in edges.items()
        },
        stats={
            "junctions": float(len(block_ids)),
            "lanes": float(len(normal)),
            "lane_km": float(sum(n[4] for n in normal) / 1000.0),
        },
    )


def _blocks(
    junctions: dict[str, tuple[float, float, str, list[str]]],
    normal: list[tuple[str, str, str, str, float, np.ndarray]],
    internal: list[str],
) -> tuple[list[str], dict[str, float], dict[str, tuple[int, ...]]]:
    """``(block ids, incident lane length by junction, the blocks of each lane)``: the blocks are the non-internal
    junctions with at least one incident passenger lane."""
    length_by_junction: dict[str, float] = {}
    for _, _, frm, to, length, _ in normal:
        for j in (frm, to):
            length_by_junction[j] = length_by_junction.get(j, 0.0) + length
    block_ids = [
        j for j, (_, _, jtype, _) in junctions.items() if jtype != "internal" and length_by_junction.get(j, 0.0) > 0.0
    ]
    index = {j: k for k, j in enumerate(block_ids)}
    lane_blocks: dict[str, tuple[int, ...]] = {}
    for lane_id, _, frm, to, _, _ in normal:
        lane_blocks[lane_id] = tuple(index[j] for j in dict.fromkeys((frm, to)) if j in index)
    for j in block_ids:
        for lane_id in junctions[j][3]:
            lane_blocks[lane_id] = (index[j],)
    for lane_id in internal:
        if lane_id not in lane_blocks:
            j = _internal_lane_junction(lane_id)
            lane_blocks[lane_id] = (index[j],) if j in index else ()
    return block_ids, length_by_junction, lane_blocks


def _edge_geometry(
    normal: list[tuple[str, str, str, str, float, np.ndarray]],
) -> tuple[list[str], np.ndarray, np.ndarray, dict[str, list[np.ndarray]], np.ndarray, list, list]:
    """``(edge ids, edge midpoints, edge lengths, lane shapes by edge, lane segments, lane midpoints, lane
    lengths)`` of the passenger lanes with a shape."""
    edges: dict[str, list[np.ndarray]] = {}
    segs: list[np.ndarray] = []
    lane_mid, lane_len = [], []
    for _, eid, _, _, length, shape in normal:
        if len(shape) >= 2:
            segs.append(np.stack([shape[:-1], shape[1:]], axis=1))
            edges.setdefault(eid, []).append(shape)
            lane_mid.append(shape.mean(axis=0))
            lane_len.append(length)
    edge_ids = sorted(edges)
    edge_mid = np.asarray([np.concatenate(edges[e]).mean(axis=0) for e in edge_ids])
    edge_len: dict[str, float] = {}
    for _, eid, _, _, length, _ in normal:
        edge_len[eid] = max(edge_len.get(eid, 0.0), length)
    edge_length = np.asarray([max(edge_len[e], 0.1) for e in edge_ids])
    segments = np.concatenate(segs) if segs else np.zeros((0, 2, 2))
    return edge_ids, edge_mid, edge_length, edges, segments, lane_mid, lane_len


def generate_grid(
    out: Path,
    junctions: int = 10,
    spacing_m: float = 100.0,
    speed_mps: float = 16.67,
    lanes: int = 1,
) -> list[str]:
    """``netgenerate --grid``: ``junctions x junctions`` nodes ``spacing_m`` apart.

    Every junction gets an actuated traffic light: with priority junctions, the
    hotspot demand gridlocks the 1-lane grid within minutes (measured), whereas
    lights keep it flowing while queues still form at the hotspots.

    Returns the netgenerate arguments used (recorded in the metadata).
    """
    args = [
        "--grid",
        "--grid.number",
        str(junctions),
        "--grid.length",
        f"{spacing_m:g}",
        "--default.speed",
        f"{speed_mps:g}",
        "--default.lanenumber",
        str(lanes),
        "--no-turnarounds",
        "true",
        "--default-junction-type",
        "traffic_light",
        "--tls.default-type",
        "actuated",
        "--seed",
        "0",
    ]
    run_tool("netgenerate", [*args, "--output-file", str(out)])
    return args


def berlin_source() -> Path:
    """The OSM-derived Berlin network shipped with SUMO (``tools/game/DRT/osm.net.xml``)."""
    path = sumo_home() / "tools" / "game" / "DRT" / "osm.net.xml"
    if not path.is_file():
        raise TraceError(f"Berlin network {path} is missing from the eclipse-sumo package")
    return path


def busiest_window(net: NetInfo, size_m: float = 1500.0, step_m: float = 50.0) -> tuple[float, float, float, float]:
    """The ``size_m`` square (network coords) holding the most passenger lane-km.

    Candidate lower-left corners lie on a ``step_m`` grid over the network's bbox; a
    lane counts when its midpoint is inside. Ties go to the first candidate in
    (y, x) order, so the choice is deterministic. Returns ``(x0, y0, x1, y1)``.
    """
    x0, y0, x1, y1 = net.bbox
    xs = np.arange(x0, max(x1 - size_m, x0) + 1e-9, step_m)
    ys = np.arange(y0, max(y1 - size_m, y0) + 1e-9, step_m)
    mx, my = net.lane_mid[:, 0], net.lane_mid[:, 1]
    best, best_xy = -1.0, (x0, y0)
    for y in ys:
        in_y = (my >= y) & (my < y + size_m)
        for x in xs:
            score = float(net.lane_length[in_y & (mx >= x) & (mx < x + size_m)].sum())
            if score > best + 1e-6:
                best, best_xy = score, (float(x), float(y))
    bx, by = best_xy
    return (round(bx, 2), round(by, 2), round(bx + size_m, 2), round(by + size_m, 2))


def crop_net(net: NetInfo, out: Path, window: tuple[float, float, float, float]) -> list[str]:
    """Cut ``window`` (network coords) out of ``net`` with netconvert, passenger roads only.

    An edge is kept when all of its passenger lanes' shape points lie inside the
    window (netconvert's ``--keep-edges.in-boundary`` would also keep edges that only
    cross it); of those, the largest connected component is kept. Returns the
    netconvert arguments used (without the edge list file).
    """
    x0, y0, x1, y1 = window
    keep = [
        e
        for e in net.edge_ids
        if net.edge_bounds[e][0] >= x0
        and net.edge_bounds[e][1] >= y0
        and net.edge_bounds[e][2] <= x1
        and net.edge_bounds[e][3] <= y1
    ]
    if not keep:
        raise TraceError(f"no passenger edge of {net.path} lies inside the window {window}")
    edge_file = Path(out).with_suffix(".keep.txt")
    edge_file.write_text("\n".join(keep) + "\n")
    args = [
        "--remove-edges.isolated",
        "true",
        "--keep-edges.components",
        "1",
        "--no-warnings",
        "true",
    ]
    run_tool(
        "netconvert",
        ["--sumo-net-file", str(net.path), "--keep-edges.input-file", str(edge_file), *args, "--output-file", str(out)],
    )
    return [f"--keep-edges: {len(keep)} passenger edges inside the window", *args]


def check_osm(src: Path) -> None:
    """Raise TraceError naming ``src`` unless it is a readable OpenStreetMap XML file.

    Reads only up to the root element: plain, gzip or bzip2, root ``<osm>``.
    """
    src = Path(src)
    if not src.is_file():
        raise TraceError(f"OSM file {src} does not exist")
    try:
        with open_input(src) as stream:
            _, root = next(iter(ET.iterparse(stream, events=("start",))))
    except ET.ParseError as exc:
        raise TraceError(f"OSM file {src} is not valid XML: {exc}") from exc
    except (OSError, EOFError, StopIteration) as exc:
        raise TraceError(f"OSM file {src} is not readable (corrupt, truncated or empty?): {exc}") from exc
    if root.tag != "osm":
        raise TraceError(
            f"OSM file {src} is not OpenStreetMap XML: its root element is <{root.tag}>, expected "
            "<osm>" + ("; give a SUMO network with --net" if root.tag == "net" else "")
        )


#: netconvert options of every OSM import (passenger roads, guessed signals/roundabouts/ramps,
#: joined junctions, largest connected component).
OSM_IMPORT_OPTIONS: tuple[str, ...] = (
    "--geometry.remove",
    "true",
    "--roundabouts.guess",
    "true",
    "--ramps.guess",
    "true",
    "--junctions.join",
    "true",
    "--tls.guess-signals",
    "true",
    "--tls.discard-simple",
    "true",
    "--tls.join",
    "true",
    "--keep-edges.by-vclass",
    VCLASS,
    "--remove-edges.isolated",
    "true",
    "--keep-edges.components",
    "1",
    "--no-warnings",
    "true",
)


def import_osm(src: Path, out: Path) -> list[str]:
    """Import an OpenStreetMap file (``.osm``, ``.osm.gz``, ``.osm.bz2``) with netconvert.

    A bzip2 file is first decompressed next to ``out`` (netconvert reads plain and gzip
    only). Returns the options used (:data:`OSM_IMPORT_OPTIONS`); raises TraceError naming
    ``src`` for an unreadable file or one without roads for passenger cars.
    """
    check_osm(src)
    readable = plain_or_gzip(Path(src), Path(out).parent)
    args = list(OSM_IMPORT_OPTIONS)
    try:
        run_tool("netconvert", ["--osm-files", str(readable), *args, "--output-file", str(out)])
    except SumoError as exc:
        if "No edges loaded" in str(exc) or "No nodes loaded" in str(exc):
            raise TraceError(
                f"OSM file {src} has no roads that allow '{VCLASS}' vehicles (netconvert: no "
                "edges left after keeping passenger roads)"
            ) from exc
        raise
    finally:
        if readable != Path(src):
            readable.unlink(missing_ok=True)
    return args
