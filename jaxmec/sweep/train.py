"""Training a group of cells as one compiled program (see :mod:`jaxmec.sweep`).

A group's ``C`` cells of ``S`` seeds each are laid out along one flattened leading axis of
``C * S`` "replicas" (cell-major: replica ``c * S + s`` is seed ``s`` of cell ``c``). The
program is the runner's, vmapped once over that axis with the same ``axis_name``::

    jax.jit(jax.vmap(algo.make_chunk(k), in_axes=(0, axes), axis_name=SEED_AXIS))(state, params)

``state`` leaves are ``[C * S, ...]``; ``params`` is the cells' ``EnvParams`` stacked along a new
leading axis and repeated per seed (``[C * S, ...]`` leaves), except the trace bank, which all
cells share and which is not copied (``axes`` maps it with ``None``). Flattening (rather than a
second ``vmap`` over cells) keeps the algorithms' ``pmax`` over the seed axis a reduction over
*every* replica, so the env's ``lax.cond`` branches (resets, truncation bootstrap) stay real
branches instead of turning into ``select``\\ s that run both sides.
"""

from __future__ import annotations

import collections
import json
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, JaxmecError
from jaxmec.sweep.spec import Group, SweepSpec

#: ``"<group id>:k<chunk>" -> times the group's chunk function was traced`` in this process
#: (a Python side effect at trace time): the evidence that a group compiles once per chunk size.
TRACE_COUNTS: collections.Counter[str] = collections.Counter()


# ----------------------------------------------------------------------------- params
def stack_env_params(params: Sequence[Any], num_seeds: int) -> tuple[Any, Any]:
    """``(stacked, in_axes)`` for the flattened ``C * S`` replica axis.

    ``params``: ``C`` EnvParams of identical structure and shapes. Every leaf but the trace
    bank becomes ``[C * S, ...]`` (cell-major, each cell's value repeated ``num_seeds`` times);
    the trace is cell 0's, with in_axes ``None`` (shared, not copied).
    """
    import jax
    import jax.numpy as jnp

    consts = [p.replace(trace=None) for p in params]
    stacked = jax.tree.map(lambda *xs: jnp.repeat(jnp.stack(xs), num_seeds, axis=0), *consts)
    axes = jax.tree.map(lambda _: 0, consts[0]).replace(trace=None)
    return stacked.replace(trace=params[0].trace), axes


def _shape_signature(params: Any) -> tuple[Any, list[tuple[tuple[int, ...], str]]]:
    import jax

    leaves, tree = jax.tree.flatten(params.replace(trace=None))
    return tree, [(tuple(np.shape(x)), str(np.asarray(x).dtype)) for x in leaves]


def _cell_desc(spec: SweepSpec, cell: Any) -> str:
    vals = ", ".join(f"{k}={v!r}" for k, v in cell.values.items())
    return f"{spec.path}: cell {cell.id} ({vals})"


def build_group(spec: SweepSpec, group: Group, traces: dict[str, Any]) -> tuple[Any, list[Any], Any]:
    """``(env, [EnvParams per cell], algorithm)`` of a group; ConfigError naming the cell if invalid."""
    from jaxmec import runner

    cfg0 = group.cells[0].cfg
    if cfg0.scenario not in traces:
        try:
            traces[cfg0.scenario] = runner.load_trace(cfg0.scenario)
        except JaxmecError as exc:
            raise ConfigError(f"{_cell_desc(spec, group.cells[0])}: scenario: {exc}") from exc
    bank = traces[cfg0.scenario]
    env, plist, sig0 = None, [], None
    for cell in group.cells:
        try:
            e, p = runner.build_env(cell.cfg, "train", bank)
        except JaxmecError as exc:
            raise ConfigError(f"{_cell_desc(spec, cell)}: {exc}") from exc
        sig = _shape_signature(p)
        if sig0 is None:
            env, sig0 = e, sig
        elif sig != sig0:
            raise ConfigError(
                f"{_cell_desc(spec, cell)}: its env_params have other shapes than those of "
                f"{group.cells[0].id} (e.g. deployment_cells given for only some cells), so they cannot "
                f"share a compiled program; sweep such values in separate sweep files"
            )
        plist.append(p)
    try:
        algo = runner.make_algorithm(cfg0, env, plist[0])
    except JaxmecError as exc:
        raise ConfigError(f"{_cell_desc(spec, group.cells[0])}: {exc}") from exc
    return env, plist, algo


def validate(spec: SweepSpec, memory_limit: str | int | None = None) -> None:
    """Build every cell's env and every group's algorithm and memory estimate; nothing is compiled."""
    import dataclasses

    from jaxmec import runner

    traces: dict[str, Any] = {}
    for g in spec.groups:
        env, plist, algo = build_group(spec, g, traces)
        gcfg = dataclasses.replace(g.cells[0].cfg, num_seeds=len(g.cells) * g.cells[0].cfg.num_seeds)
        try:
            abstract = runner.abstract_states(gcfg, algo, plist[0])
            runner.check_memory(runner.estimate_memory(gcfg, env, plist[0], algo, abstract), memory_limit)
        except JaxmecError as exc:
            raise ConfigError(f"{spec.path}: group {g.id} ({len(g.cells)} cells x {g.cells[0].cfg.num_seeds} "
                              f"seeds in one program): {exc}") from exc


# ----------------------------------------------------------------------------- training
def _slice(tree: Any, lo: int, hi: int) -> Any:
    import jax

    return jax.tree.map(lambda x: x[lo:hi], tree)


def _resume_point(cells: Sequence[Any], dirs: Sequence[Path], abstract: Any) -> tuple[int, list[Any], list[list]]:
    """``(update, per-cell states, per-cell metric rows)`` of the newest checkpoint all cells have.

    ``(0, [], [[]...])`` when some cell has no usable run folder or no common checkpoint.
    """
    from jaxmec import runner
    from jaxmec.train_config import load_json, to_dict

    empty: tuple[int, list[Any], list[list]] = (0, [], [[] for _ in cells])
    common: set[int] | None = None
    for cell, d in zip(cells, dirs, strict=True):
        try:
            if to_dict(load_json(d / "config.json")) != to_dict(cell.cfg):
                return empty
        except JaxmecError:
            return empty
        steps = set(runner.checkpoint_steps(d))
        common = steps if common is None else common & steps
    if not common:
        return empty
    step = max(common)
    states, rows = [], []
    for d in dirs:
        runner.remove_stale_temps(d)
        state, _ = runner.restore_state(d, abstract, step)
        states.append(state)
        by_key = {(r["update"], r["seed"]): r for r in runner.read_metrics(d) if r["update"] <= step}
        rows.append([by_key[k] for k in sorted(by_key)])
    return step, states, rows


def train_group(
    spec: SweepSpec,
    group: Group,
    out: Path,
    on_cell: Callable[[Any, dict[str, Any]], None],
    traces: dict[str, Any],
    progress: bool = True,
    log: Callable[[str], None] = print,
) -> dict[str, Any]:
    """Train (or continue) one group; returns ``{"status", "wall_time_s", "updates", "traces"}``.

    ``on_cell(cell, info)`` is called when a cell finishes or fails (``info``: ``status``,
    ``final_train_mos``, ``error``...), so the caller can record it at once. ``status`` is
    ``done``, or ``interrupted`` (SIGINT/SIGTERM; checkpoints written; ``signal`` is set).
    """
    import jax
    import jax.numpy as jnp
    import orbax.checkpoint as ocp

    from jaxmec import runner
    from jaxmec.algorithms import SEED_AXIS

    cells = group.cells
    n_cells, cfg0 = len(cells), cells[0].cfg
    seeds = cfg0.num_seeds
    env, plist, algo = build_group(spec, group, traces)
    stacked, axes = stack_env_params(plist, seeds)
    abstract = runner.abstract_states(cfg0, algo, plist[0])
    dirs = [out / c.dirname for c in cells]
    done_updates, parts, rows = _resume_point(cells, dirs, abstract)
    if parts:
        state = jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *parts)
        log(f"jaxmec sweep: group {group.id}: resuming from checkpoint {done_updates} of {algo.num_updates}")
    else:
        for c, d in zip(cells, dirs, strict=True):
            runner.create_run_dir(d, c.cfg, overwrite=True)
        keys = jnp.concatenate([jax.random.split(jax.random.PRNGKey(c.cfg.seed), seeds) for c in cells])
        state = jax.jit(jax.vmap(algo.init, in_axes=(0, axes)))(keys, stacked)
    wall_offset = float(rows[0][-1].get("wall_time_s") or 0.0) if rows[0] else 0.0
    info_base = {
        "algo": algo.name, "describe": algo.describe, "num_updates": algo.num_updates,
        "steps_per_update": algo.steps_per_update, "num_agents": env.num_agents,
        "num_actions": env.num_actions, "versions": runner.versions(),
        "sweep": {"config": str(spec.path), "group": group.id, "cells_in_program": n_cells},
    }

    def write_info(i: int, **extra: Any) -> None:
        runner.atomic_write_text(dirs[i] / "run.json", json.dumps({**info_base, **extra}, indent=2) + "\n")

    for i in range(n_cells):
        runner.write_metrics(dirs[i], rows[i])
        write_info(i, status="running")

    chunks: dict[int, Any] = {}

    def get_chunk(k: int) -> Any:
        if k not in chunks:
            inner = algo.make_chunk(k)

            def counted(s: Any, p: Any) -> Any:
                TRACE_COUNTS[f"{group.id}:k{k}"] += 1  # runs once per trace, not per call
                return inner(s, p)

            fn = jax.vmap(counted, in_axes=(0, axes), axis_name=SEED_AXIS)
            chunks[k] = jax.jit(fn, donate_argnums=(0,))
        return chunks[k]

    prefix = f"{group.id}:"
    traces_before = sum(v for key, v in TRACE_COUNTS.items() if key.startswith(prefix))
    total = algo.num_updates
    active = [True] * n_cells
    watched = [{k for k in runner.LOSS_KEYS if any(r.get(k) is not None for r in rows[i])} for i in range(n_cells)]
    check_params = algo.policy_params(state) is not state
    mngrs = [runner._checkpoint_manager(d, cfg0.keep_checkpoints) for d in dirs]
    last_saved = done_updates if done_updates else -1

    def save(step: int) -> None:
        nonlocal last_saved
        for i in range(n_cells):
            if not active[i]:
                continue
            runner.write_metrics(dirs[i], rows[i])
            if step not in mngrs[i].all_steps():
                mngrs[i].save(step, args=ocp.args.StandardSave(_slice(state, i * seeds, (i + 1) * seeds)))
        for i in range(n_cells):
            mngrs[i].wait_until_finished()
        last_saved = step

    def fail(i: int, u: int, k: int, bad: tuple[int, str]) -> None:
        idx, what = bad
        where = f"update {u + idx + 1}" if what != "parameters" else f"updates {u + 1}-{u + k}"
        msg = f"training diverged: non-finite {what} at {where}"
        active[i] = False
        runner.write_metrics(dirs[i], rows[i])
        write_info(i, status="failed", error=msg, updates_done=u)
        log(f"jaxmec sweep: cell {cells[i].id}: {msg}; the other cells of group {group.id} continue")
        on_cell(cells[i], {"status": "failed", "error": msg})

    from tqdm import tqdm

    bar = tqdm(total=total, initial=done_updates, disable=not progress, unit="upd", dynamic_ncols=True,
               desc=f"{group.id} ({n_cells} cells)")
    u = done_updates
    t_start = time.perf_counter()
    last_flush = t_start
    stopper = runner._StopOnSignal()
    try:
        with stopper:
            while u < total and stopper.signum is None and any(active):
                k = cfg0.updates_per_chunk
                if cfg0.checkpoint_every:
                    k = min(k, cfg0.checkpoint_every - u % cfg0.checkpoint_every)
                k = min(k, total - u)
                t0 = time.perf_counter()
                state, metrics = get_chunk(k)(state, stacked)
                metrics = jax.device_get(metrics)
                dt = time.perf_counter() - t0
                sps = k * algo.steps_per_update * n_cells * seeds / dt
                wall = wall_offset + time.perf_counter() - t_start
                for i in range(n_cells):
                    if not active[i]:
                        continue
                    m = {name: np.asarray(v).reshape(n_cells, seeds, k)[i] for name, v in metrics.items()}
                    bad = runner._first_bad_update(m, watched[i], k)
                    if bad is None and check_params and runner._nonfinite_params(
                        algo.policy_params(_slice(state, i * seeds, (i + 1) * seeds))
                    ):
                        bad = (0, "parameters")
                    if bad is not None:
                        fail(i, u, k, bad)
                        continue
                    for j in range(k):
                        for s in range(seeds):
                            row: dict[str, Any] = {"update": u + j + 1, "seed": s,
                                                   "env_steps": (u + j + 1) * algo.steps_per_update}
                            row.update({name: float(v[s, j]) for name, v in m.items()})
                            row["sps"] = sps
                            row["wall_time_s"] = wall
                            rows[i].append(row)
                    watched[i] |= {n for n in runner.LOSS_KEYS if n in m and np.isfinite(m[n]).any()}
                u += k
                mos = np.nanmean([r["mean_mos"] for i in range(n_cells) if active[i] for r in rows[i][-seeds:]] or
                                 [np.nan])
                bar.set_postfix(sps=f"{sps:,.0f}", mos=f"{mos:.3f}", refresh=False)
                bar.update(k)
                if (cfg0.checkpoint_every and u % cfg0.checkpoint_every == 0) or u == total:
                    save(u)
                    last_flush = time.perf_counter()
                elif time.perf_counter() - last_flush > runner.METRICS_FLUSH_S:
                    for i in range(n_cells):
                        if active[i]:
                            runner.write_metrics(dirs[i], rows[i])
                    last_flush = time.perf_counter()
            if stopper.signum is not None and u != last_saved:
                save(u)
    finally:
        bar.close()
        for mg in mngrs:
            mg.close()
    wall = wall_offset + time.perf_counter() - t_start
    n_traces = sum(v for key, v in TRACE_COUNTS.items() if key.startswith(prefix)) - traces_before
    if stopper.signum is not None:
        import signal

        for i in range(n_cells):
            if active[i]:
                write_info(i, status="interrupted", updates_done=u)
        name = signal.Signals(stopper.signum).name
        return {"status": "interrupted", "signal": int(stopper.signum), "signal_name": name,
                "updates": u, "wall_time_s": wall, "traces": n_traces}
    for i in range(n_cells):
        if not active[i]:
            continue
        write_info(i, status="finished", updates_done=u)
        last = rows[i][-seeds:]
        mos = float(np.nanmean([r["mean_mos"] for r in last])) if last else float("nan")
        on_cell(cells[i], {"status": "trained", "final_train_mos": mos, "updates": u})
    log(f"jaxmec sweep: group {group.id}: {n_cells} cell(s) trained in {wall:.1f} s "
        f"({n_traces} chunk trace(s) in this process)")
    return {"status": "done", "updates": u, "wall_time_s": wall, "traces": n_traces}
