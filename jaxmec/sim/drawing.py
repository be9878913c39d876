"""Drawing one slot of an episode: UAVs, coverage, vehicles, BS (matplotlib, no pyplot).

A *frame* is a dict of one slot's NumPy arrays (`SLOT_KEYS`, from `slot_frame`) and of the map's
geometry (`SCENE_KEYS`, from `scene`). `draw_frame` draws it on a matplotlib ``Axes``; `frame_rgb` renders
it to an ``[H, W, 3]`` uint8 image. ``jaxmec render`` (`jaxmec.experiment.render`) and the PettingZoo
adapter's ``render()`` draw with these. Vehicles are coloured by MOS (red 1 -> green 4.5); a vehicle
served by a UAV has the UAV's colour as its edge; the UAVs' coverage circles have radius
``coverage_radius_m``; the BS is the black triangle.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import jax
import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from jaxmec.sim import physics
from jaxmec.sim.config import EnvConfig
from jaxmec.sim.env import UAVMecEnv
from jaxmec.sim.params import EnvParams, map_view
from jaxmec.sim.types import EnvState

SLOT_KEYS: tuple[str, ...] = ("uav_xyz", "vehicle_xy", "present", "mos", "serving", "mean_mos", "offloading_rate")
"""One slot's quantities of a frame: ``uav_xyz [N, 3]``, ``vehicle_xy [M, 2]``, ``present [M]``, ``mos [M]``,
``serving [M]`` (0 = BS, n = UAV n), ``mean_mos`` and ``offloading_rate`` (scalars)."""
SCENE_KEYS: tuple[str, ...] = ("area", "bs", "radius", "roads")
"""The map's part of a frame: ``area (x_m, y_m)``, ``bs (x, y)``, the coverage ``radius`` (m) and the road
segments ``roads [R, 2, 2]``."""


def slot_frame(config: EnvConfig, params: EnvParams, state: EnvState) -> dict[str, jax.Array]:
    """The `SLOT_KEYS` of ``state``'s slot (jit- and vmap-able): its physics replayed with the fixed key 0."""
    key = jax.random.PRNGKey(0)
    res = physics.simulate_slot(config, key, state.uav_cell, state.trace_seed, state.frame, params)
    return {
        "uav_xyz": res.uav_xyz,
        "vehicle_xy": res.vehicle_xy,
        "present": res.present,
        "mos": res.mos,
        "serving": res.association.argmax(-2),
        "mean_mos": res.metrics["mean_mos"],
        "offloading_rate": res.metrics["offloading_rate"],
    }


def scene(env: UAVMecEnv, params: EnvParams, trace_seed: int) -> dict[str, Any]:
    """The `SCENE_KEYS` of trace seed ``trace_seed``'s map, plus ``map``: its name (several maps) or None."""
    view = map_view(params, int(trace_seed))
    roads, name = view.trace.road_segments, None
    if env.maps is not None:
        p = env.maps.map_of_seed(int(trace_seed))
        roads, name = env.maps.banks[p].road_segments, env.maps.names[p]
    return {
        "area": np.asarray(view.trace.area),
        "bs": np.asarray(view.bs_position_m),
        "radius": float(params.coverage_radius_m),
        "roads": np.asarray(roads),
        "map": name,
    }


def frame_at(episode: Mapping[str, Any], t: int) -> dict[str, Any]:
    """Slot ``t`` of an episode (`SLOT_KEYS` stacked on a leading slot axis, plus `SCENE_KEYS`) as a frame."""
    return {**{k: episode[k][t] for k in SLOT_KEYS}, **{k: episode[k] for k in SCENE_KEYS}}


def draw_frame(ax: Any, frame: Mapping[str, Any], slot: int, trail: np.ndarray | None = None) -> None:
    """Draw ``frame`` (`SLOT_KEYS` and `SCENE_KEYS`) on the matplotlib ``Axes`` ``ax``, cleared first.

    Args:
      ax: the axes.
      frame: one slot's arrays and the map's geometry.
      slot: the slot's index, shown in the title.
      trail: ``[T, N, 2+]`` the UAVs' positions so far, drawn as lines; None for none.
    """
    ax.clear()
    x_m, y_m = frame["area"]
    if frame["roads"].size:
        ax.add_collection(LineCollection(frame["roads"], colors="0.85", linewidths=0.6, zorder=0))
    n = frame["uav_xyz"].shape[0]
    colours = matplotlib.colormaps["tab10"](np.arange(n) % 10)
    pres = np.asarray(frame["present"], bool)
    vxy = frame["vehicle_xy"][pres]
    serving = frame["serving"][pres]
    edge = np.where(serving[:, None] > 0, colours[np.maximum(serving - 1, 0)], (0.3, 0.3, 0.3, 1))
    ax.scatter(
        vxy[:, 0],
        vxy[:, 1],
        c=frame["mos"][pres],
        cmap="RdYlGn",
        vmin=1.0,
        vmax=4.5,
        s=18,
        edgecolors=edge,
        linewidths=1.0,
        zorder=2,
    )
    ax.scatter(*frame["bs"], marker="^", s=160, c="k", zorder=4, label="BS")
    for i in range(n):
        u = frame["uav_xyz"][i]
        ax.add_patch(Circle(u[:2], frame["radius"], fill=False, ec=colours[i], lw=1.2, alpha=0.8))
        if trail is not None:
            ax.plot(trail[:, i, 0], trail[:, i, 1], "-", color=colours[i], lw=1.0, alpha=0.6, zorder=3)
        ax.scatter(u[0], u[1], marker="X", s=90, color=colours[i], edgecolors="k", zorder=5)
    ax.set_xlim(0, x_m)
    ax.set_ylim(0, y_m)
    ax.set_aspect("equal")
    ax.set_title(
        f"slot {slot}: mean MOS {frame['mean_mos']:.2f}, offloaded {frame['offloading_rate']:.0%}",
        fontsize=9,
    )
    ax.tick_params(labelsize=7)


def frame_rgb(frame: Mapping[str, Any], slot: int, trail: np.ndarray | None = None, size_px: int = 480) -> np.ndarray:
    """``[size_px, size_px, 3]`` uint8: `draw_frame` on a square figure rendered by matplotlib's Agg canvas."""
    fig = Figure(figsize=(size_px / 100, size_px / 100), dpi=100, layout="constrained")
    canvas = FigureCanvasAgg(fig)
    draw_frame(fig.add_subplot(), frame, slot, trail)
    canvas.draw()
    return np.array(canvas.buffer_rgba())[..., :3]
