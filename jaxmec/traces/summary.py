"""Human-readable summaries (``jaxmec traces info``) and a picture (``traces plot``)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.collections import LineCollection

from jaxmec.traces import health
from jaxmec.traces.health import DEFAULT_LAMBDA, STUCK_SPEED_MPS, STUCK_TIME_S
from jaxmec.traces.schema import TraceBank

__all__ = ["DEFAULT_LAMBDA", "format_info", "plot_bank", "summarize"]


def summarize(bank: TraceBank, lam: float = DEFAULT_LAMBDA) -> dict[str, Any]:
    """Statistics of a bank: vehicles present, overflow, densities and short blocks.

    Short blocks are blocks with ``block_density > lam`` (veh/m), counted per frame
    over all seeds and frames.
    """
    present = np.asarray(bank.present)
    n = present.sum(axis=2)  # [S, T]
    dens = np.asarray(bank.block_density)
    short = (dens > lam).sum(axis=2)  # [S, T]
    T = bank.num_frames
    quarters = [short[:, q * T // 4 : (q + 1) * T // 4] for q in range(4)] if T >= 4 else [short]
    return {
        "area_m": [float(v) for v in np.asarray(bank.area)],
        "S": bank.num_seeds,
        "T": bank.num_frames,
        "M": bank.num_slots,
        "K": bank.num_blocks,
        "E": int(np.asarray(bank.road_segments).shape[0]),
        "dt_s": bank.dt_s,
        "present_min": int(n.min()),
        "present_mean": float(n.mean()),
        "present_max": int(n.max()),
        "overflow": [int(v) for v in np.asarray(bank.overflow)],
        "density_mean": float(dens.mean()),
        "density_max": float(dens.max()),
        "lambda": lam,
        "short_min": int(short.min()),
        "short_mean": float(short.mean()),
        "short_max": int(short.max()),
        "short_share": float((short >= 1).mean()),
        "short_mean_by_quarter": [float(q.mean()) for q in quarters],
    }


def format_info(
    bank: TraceBank,
    name: str,
    lam: float = DEFAULT_LAMBDA,
    stuck_speed_mps: float = STUCK_SPEED_MPS,
    stuck_time_s: float = STUCK_TIME_S,
) -> str:
    """The text printed by ``jaxmec traces info``: sizes, vehicles, short blocks, the demand
    and the health report (:mod:`jaxmec.traces.health`, with warnings above its limits)."""
    s = summarize(bank, lam)
    meta = bank.meta
    lines = [
        f"trace bank: {name}",
        f"  scenario: {meta.get('scenario')}   SUMO {meta.get('sumo_version')}   "
        f"schema v{meta.get('schema_version')}   jaxmec {meta.get('jaxmec_version')}",
        f"  area: {s['area_m'][0]:.1f} m x {s['area_m'][1]:.1f} m   BS at "
        f"({float(bank.bs_position[0]):.1f}, {float(bank.bs_position[1]):.1f}) m",
        f"  S={s['S']} seeds {meta.get('seeds')}   T={s['T']} frames x dt={s['dt_s']:g} s "
        f"(warm-up {meta.get('warmup_s', 0):g} s not recorded)   M={s['M']} slots   "
        f"K={s['K']} blocks   E={s['E']} road segments",
        f"  vehicles present per frame: min {s['present_min']}  mean {s['present_mean']:.1f}"
        f"  max {s['present_max']}   overflow (vehicle-frames) per seed: {s['overflow']}",
        f"  block density (veh/m): mean {s['density_mean']:.4f}  max {s['density_max']:.4f}",
        f"  short blocks (D_k > {lam:g} veh/m) per frame: min {s['short_min']}  mean "
        f"{s['short_mean']:.2f}  max {s['short_max']};  frames with >= 1 short block: "
        f"{100 * s['short_share']:.1f}%",
        "  short blocks per frame by quarter of the recording (mean): "
        + "  ".join(f"{v:.2f}" for v in s["short_mean_by_quarter"]),
    ]
    ins = meta.get("insertion", {})
    if "period_s" in ins:
        lines.append(f"  insertion: randomTrips, one trip every {ins['period_s']:g} s" + _calibration_text(ins))
    gl = meta.get("anti_gridlock") or {}
    lines.append(
        "  gridlock measures: "
        + (
            ("on: " + " ".join(gl.get("sumo_options", []) + gl.get("randomtrips_options", [])))
            if gl.get("enabled")
            else "off"
        )
    )
    report = health.assess(bank, stuck_speed_mps, stuck_time_s, lam)
    lines += health.format_health(report)
    problems = health.problems(report, ins.get("target_vehicles"), bool(gl.get("enabled")))
    lines += [f"  health: WARNING: {msg}" for msg in problems] or ["  health: ok (no limit exceeded)"]
    plan = meta.get("hotspots") or {}
    if plan.get("hotspots"):
        bounds = plan.get("period_bounds_s", [])
        lines.append(
            f"  hotspot plan: {plan['periods']} periods (sim time s) "
            + ", ".join(f"[{a:g}, {b:g})" for a, b in bounds)
            + f"; base weight {plan['base']:g}"
        )
        for h in plan["hotspots"]:
            lines.append(
                f"    {h['name']:<6} centre ({h['centre_m'][0]:.0f}, {h['centre_m'][1]:.0f}) m  "
                f"sigma {h['sigma_m']:.0f} m  strength per period " + " ".join(f"{v:g}" for v in h["strength"])
            )
    else:
        lines.append("  hotspot plan: none (uniform or user-given demand)")
    return "\n".join(lines)


def _calibration_text(ins: dict[str, Any]) -> str:
    """``', calibrated for --vehicles N in K pilot runs'`` when the bank was calibrated."""
    if ins.get("target_vehicles") is None:
        return ""
    return (
        f", calibrated for --vehicles {ins['target_vehicles']:g} in "
        f"{len(ins.get('calibration', []))} pilot runs of the first seed"
    )


def plot_bank(bank: TraceBank, out: Path, title: str | None = None, cell_m: float = 25.0) -> Path:
    """Draw road segments, the time-averaged vehicle-density heat map and the BS to ``out``.

    The heat map counts present vehicles per ``cell_m`` x ``cell_m`` cell, averaged over
    all frames and seeds (vehicles per cell).
    """
    matplotlib.use("Agg")
    area = np.asarray(bank.area, np.float64)
    nx, ny = max(int(np.ceil(area[0] / cell_m)), 1), max(int(np.ceil(area[1] / cell_m)), 1)
    pos = np.asarray(bank.positions)[np.asarray(bank.present)]
    hist, _, _ = np.histogram2d(pos[:, 0], pos[:, 1], bins=[nx, ny], range=[[0, nx * cell_m], [0, ny * cell_m]])
    hist /= bank.num_seeds * bank.num_frames
    fig, ax = plt.subplots(figsize=(7.5, 7.5 * area[1] / area[0] * 0.9 + 0.8), dpi=120)
    im = ax.imshow(
        np.ma.masked_equal(hist.T, 0.0),
        origin="lower",
        extent=(0, nx * cell_m, 0, ny * cell_m),
        cmap="inferno_r",
        interpolation="nearest",
        alpha=0.9,
    )
    ax.add_collection(LineCollection(list(np.asarray(bank.road_segments)), colors="0.55", linewidths=0.6, zorder=2))
    bs = np.asarray(bank.bs_position)
    ax.plot(
        bs[0],
        bs[1],
        marker="^",
        color="tab:blue",
        markersize=12,
        markeredgecolor="k",
        zorder=4,
        label="BS",
        linestyle="none",
    )
    plan = bank.meta.get("hotspots") or {}
    for h in plan.get("hotspots", []):
        ax.annotate(h["name"], h["centre_m"], color="tab:green", fontsize=9, ha="center", zorder=5)
    ax.set_xlim(0, area[0])
    ax.set_ylim(0, area[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    s = summarize(bank)
    ax.set_title(
        title
        or f"{bank.meta.get('scenario')}: S={s['S']}, T={s['T']} x {bank.dt_s:g} s, "
        f"mean {s['present_mean']:.0f} vehicles"
    )
    ax.legend(loc="upper right")
    fig.colorbar(im, ax=ax, shrink=0.8, label=f"mean vehicles per {cell_m:g} m cell")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    plt.close(fig)
    return out
