"""Training a group of cells as one compiled program, with the one training loop.

A group's ``C`` cells of ``S`` seeds each are the loop's runs: replica ``c * S + s`` is seed ``s``
of cell ``c``, and the program is the training loop's chunk vmapped once over that axis::

    jax.jit(jax.vmap(algo.make_chunk(k), in_axes=(0, axes), axis_name=SEED_AXIS))(state, params)

``params`` is the cells' ``EnvParams`` stacked along a new leading axis and repeated per seed
(``[C * S, ...]`` leaves), except the trace bank, which all cells share and which is not copied
(``axes`` maps it with ``None``). Flattening (rather than a second ``vmap`` over cells) keeps the
algorithms' ``pmax`` over the seed axis a reduction over *every* replica, so the env's
``lax.cond`` branches (resets, truncation bootstrap) stay real branches.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from jaxmec.errors import ConfigError, JaxmecError
from jaxmec.experiment import loop, rundir, trackers
from jaxmec.experiment.config import config_dict, load_json
from jaxmec.experiment.experiment import Experiment, make_env, resolve_deployment
from jaxmec.experiment.memory import check_memory, estimate_memory
from jaxmec.experiment.sweep.spec import Group, SweepSpec
from jaxmec.experiment.train import run_info, schedule_of
from jaxmec.traces.scenarios import load_scenario, split_trace


def stack_env_params(params: Sequence[Any], num_seeds: int) -> tuple[Any, Any]:
    """``(stacked, in_axes)`` for the flattened ``C * S`` replica axis.

    ``params``: ``C`` EnvParams of identical structure and shapes. Every leaf but the trace bank
    becomes ``[C * S, ...]`` (cell-major, each cell's value repeated ``num_seeds`` times); the
    trace is cell 0's, with in_axes ``None`` (shared, not copied).
    """
    consts = [p.replace(trace=None) for p in params]
    stacked = jax.tree.map(lambda *xs: jnp.repeat(jnp.stack(xs), num_seeds, axis=0), *consts)
    axes = jax.tree.map(lambda _: 0, consts[0]).replace(trace=None)
    return stacked.replace(trace=params[0].trace), axes


def _shape_signature(params: Any) -> tuple[Any, list[tuple[tuple[int, ...], str]]]:
    leaves, tree = jax.tree.flatten(params.replace(trace=None))
    return tree, [(tuple(np.shape(x)), str(np.asarray(x).dtype)) for x in leaves]


def cell_desc(spec: SweepSpec, cell: Any) -> str:
    """``FILE: cell c003 (key=value, ...)`` for error messages."""
    vals = ", ".join(f"{k}={v!r}" for k, v in cell.values.items())
    return f"{spec.path}: cell {cell.id} ({vals})"


@dataclasses.dataclass(frozen=True)
class GroupBuild:
    """A group made concrete: cell 0's experiment and every cell's env params (training and eval)."""

    exp: Experiment
    params: list[Any]
    eval_params: list[Any]


def build_group(spec: SweepSpec, group: Group, banks: dict[str, Any]) -> GroupBuild:
    """The group's experiment and per-cell params; ConfigError naming the cell if invalid."""
    cfg0 = group.cells[0].cfg
    if cfg0.scenario not in banks:
        try:
            banks[cfg0.scenario] = load_scenario(cfg0.scenario)
        except JaxmecError as exc:
            raise ConfigError(f"{cell_desc(spec, group.cells[0])}: scenario: {exc}") from exc
    bank = banks[cfg0.scenario]
    train_bank, eval_bank = split_trace(bank, cfg0.eval_trace_seeds)
    try:
        exp = Experiment.build(cfg0, bank)
    except JaxmecError as exc:
        raise ConfigError(f"{cell_desc(spec, group.cells[0])}: {exc}") from exc
    plist, elist, sig0 = [], [], _shape_signature(exp.env_params)
    for cell in group.cells:
        try:
            cfg = resolve_deployment(cell.cfg, train_bank)
            p = make_env(cfg, train_bank)[1]
            e = make_env(cfg, eval_bank)[1]
        except JaxmecError as exc:
            raise ConfigError(f"{cell_desc(spec, cell)}: {exc}") from exc
        if _shape_signature(p) != sig0:
            raise ConfigError(
                f"{cell_desc(spec, cell)}: its env_params have other shapes than those of "
                f"{group.cells[0].id} (e.g. deployment_cells given for only some cells), so they cannot "
                f"share a compiled program; sweep such values in separate sweep files"
            )
        plist.append(p)
        elist.append(e)
    return GroupBuild(exp, plist, elist)


def validate(spec: SweepSpec, memory_limit: str | int | None = None) -> None:
    """Build every cell's env and every group's algorithm and memory estimate; nothing is compiled."""
    banks: dict[str, Any] = {}
    for g in spec.groups:
        gb = build_group(spec, g, banks)
        gcfg = dataclasses.replace(gb.exp.cfg, num_seeds=len(g.cells) * gb.exp.cfg.num_seeds)
        try:
            exp = Experiment.build(gcfg, banks[gcfg.scenario])
            check_memory(estimate_memory(gcfg, exp.env, exp.env_params, exp.algo, exp.abstract_state), memory_limit)
        except JaxmecError as exc:
            raise ConfigError(
                f"{spec.path}: group {g.id} ({len(g.cells)} cells x {gb.exp.cfg.num_seeds} seeds in one program): {exc}"
            ) from exc


def _resume(cells: Sequence[Any], dirs: Sequence[Path], abstract: Any) -> tuple[int, list[Any], list[list]]:
    """``(update, per-cell states, per-cell rows)`` of the newest checkpoint all cells share (0 if none)."""
    empty: tuple[int, list[Any], list[list]] = (0, [], [[] for _ in cells])
    for cell, d in zip(cells, dirs, strict=True):
        try:
            if config_dict(load_json(d / "config.json")) != config_dict(cell.cfg):
                return empty
        except JaxmecError:
            return empty
    got = loop.resume_point(dirs, abstract, move_corrupt=True)
    if got is None:
        return empty
    step, states = got
    for d in dirs:
        rundir.remove_stale_temps(d)
    return step, states, [rundir.rows_up_to(d, step) for d in dirs]


def train_group(
    spec: SweepSpec,
    group: Group,
    out: Path,
    on_cell: Callable[[Any, dict[str, Any]], None],
    banks: dict[str, Any],
    progress: bool = True,
    log: Callable[[str], None] = print,
    logger: str = "none",
) -> dict[str, Any]:
    """Train (or continue) one group; returns ``{"status", "wall_time_s", "updates", "traces"}``.

    ``on_cell(cell, info)`` is called when a cell finishes or fails (``info``: ``status``,
    ``final_train_mos``, ``error``...). ``status`` is ``done``, or ``interrupted`` (SIGINT/SIGTERM;
    checkpoints written; ``signal`` and ``signal_name`` are set). ``logger``: each cell logs to its
    own experiment tracker in its run folder (:mod:`jaxmec.experiment.trackers`).
    """
    cells = group.cells
    gb = build_group(spec, group, banks)
    exp, seeds = gb.exp, gb.exp.cfg.num_seeds
    algo = exp.algo
    stacked, axes = stack_env_params(gb.params, seeds)
    dirs = [out / c.dirname for c in cells]
    done, states, rows = _resume(cells, dirs, exp.abstract_state)
    if states:
        state = loop.concat_replicas(states)
        log(f"jaxmec sweep: group {group.id}: resuming from checkpoint {done} of {algo.num_updates}")
    else:
        for c, d in zip(cells, dirs, strict=True):
            rundir.create_run_dir(d, c.cfg, overwrite=True)
        keys = jnp.concatenate([jax.random.split(jax.random.PRNGKey(c.cfg.seed), seeds) for c in cells])
        state = jax.jit(jax.vmap(algo.init, in_axes=(0, axes)))(keys, stacked)
    info = {**run_info(exp), "sweep": {"config": str(spec.path), "group": group.id, "cells_in_program": len(cells)}}
    info.update(trackers.run_info_entries(logger, [x for d in dirs for x in trackers.recorded_loggers(d)]))
    prefix = f"{group.id}:"
    traces_before = sum(v for key, v in loop.TRACE_COUNTS.items() if key.startswith(prefix))
    resume_step = done * algo.steps_per_update if states else None
    runs = [
        loop.RunState(d, r, tracker=trackers.open_tracker(logger, d, seeds, config_dict(c.cfg), resume_step))
        for c, d, r in zip(cells, dirs, rows, strict=True)
    ]
    result = loop.train_loop(
        algo,
        runs,
        state,
        stacked,
        schedule_of(exp.cfg, algo.num_updates),
        seeds,
        done,
        info,
        params_axes=axes,
        progress=progress,
        desc=f"{group.id} ({len(cells)} cells)",
        label=group.id,
    )
    n_traces = sum(v for key, v in loop.TRACE_COUNTS.items() if key.startswith(prefix)) - traces_before
    return _group_result(group, result, seeds, n_traces, on_cell, log)


def _group_result(
    group: Group,
    result: loop.LoopResult,
    seeds: int,
    n_traces: int,
    on_cell: Callable[[Any, dict[str, Any]], None],
    log: Callable[[str], None],
) -> dict[str, Any]:
    """:func:`train_group`'s result; ``on_cell`` hears of each failed cell, and (unless interrupted) of each
    trained one with its final training MOS."""
    cells = group.cells
    for cell, run in zip(cells, result.runs, strict=True):
        if run.status == "failed":
            log(f"jaxmec sweep: cell {cell.id}: {run.error}; the other cells of group {group.id} continue")
            on_cell(cell, {"status": "failed", "error": run.error})
    if result.interrupted and result.signum is not None:
        return {
            "status": "interrupted",
            "signal": int(result.signum),
            "signal_name": result.interrupted,
            "updates": result.updates,
            "wall_time_s": result.wall_time_s,
            "traces": n_traces,
        }
    for cell, run in zip(cells, result.runs, strict=True):
        if run.status == "finished":
            last = run.rows[-seeds:]
            mos = float(np.nanmean([r["mean_mos"] for r in last])) if last else float("nan")
            on_cell(cell, {"status": "trained", "final_train_mos": mos, "updates": result.updates})
    log(
        f"jaxmec sweep: group {group.id}: {len(cells)} cell(s) trained in {result.wall_time_s:.1f} s "
        f"({n_traces} chunk trace(s) in this process)"
    )
    return {"status": "done", "updates": result.updates, "wall_time_s": result.wall_time_s, "traces": n_traces}
