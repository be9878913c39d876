"""The one training loop: jitted chunks of updates over a replica axis, and the Python work between them.

``jaxmec train`` (one run folder) and ``jaxmec sweep`` (a group of run folders compiled together)
both call :func:`train_loop`. The training state has a leading *replica* axis of ``C * S``
entries: run ``c``'s seed ``s`` is replica ``c * S + s``. One chunk is::

    jax.jit(jax.vmap(algo.make_chunk(k), in_axes=(0, params_axes), axis_name=SEED_AXIS))(state, env_params)

(:func:`jit_chunk`, partitioned over a device mesh when the layout has one). Between chunks the
loop appends one metrics row per (update, seed) to each run (and sends them to the run's
experiment tracker, :mod:`jaxmec.experiment.trackers`), watches for divergence (a
non-finite loss of ``algo.loss_names`` or parameter: that run stops, the others go on), updates
the progress bar, rewrites the metrics files every few seconds, and saves an orbax checkpoint of
each run's slice of the state every ``checkpoint_every`` updates (metrics first, so a checkpoint
always has its rows). SIGINT/SIGTERM stop it after the current chunk with a checkpoint.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import signal
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from tqdm import tqdm

from jaxmec.agents.base import SEED_AXIS, Algorithm
from jaxmec.experiment import devices, guards, rundir, trackers
from jaxmec.experiment.rundir import csv_columns

#: ``"<label>:k<chunk>" -> times that chunk function was traced`` in this process (a Python side
#: effect at trace time): the evidence that a program compiles once per chunk size.
TRACE_COUNTS: collections.Counter[str] = collections.Counter()

#: Seconds between rewrites of the metrics files (and always at checkpoints / the end).
METRICS_FLUSH_S: float = 5.0


@dataclasses.dataclass
class RunState:
    """One run folder trained by the loop: its rows so far, how it stands, its experiment tracker.

    The loop sends each chunk's new rows to ``tracker`` and closes it when it ends (however it ends).
    """

    out_dir: Path
    rows: list[dict[str, Any]]
    active: bool = True
    error: str | None = None
    status: str = "running"
    tracker: trackers.Tracker = dataclasses.field(default_factory=trackers.NullTracker)


@dataclasses.dataclass(frozen=True)
class Schedule:
    """How far and in which steps the loop trains (from the training config)."""

    num_updates: int
    updates_per_chunk: int
    checkpoint_every: int
    keep_checkpoints: int
    stop_after: int | None = None


@dataclasses.dataclass
class LoopResult:
    """What :func:`train_loop` did: ``updates`` done (all runs), wall time, the stopping signal, the runs."""

    updates: int
    wall_time_s: float
    signum: int | None
    runs: list[RunState]

    @property
    def interrupted(self) -> str | None:
        return signal.Signals(self.signum).name if self.signum is not None else None


def jit_chunk(
    algo: Algorithm,
    k: int,
    layout: devices.Layout = devices.SINGLE,
    shardings: Any = None,
    params_axes: Any = None,
    label: str = "train",
    donate: bool = True,
) -> Any:
    """``jit(vmap(algo.make_chunk(k), in_axes=(0, params_axes), axis_name=SEED_AXIS))``, partitioned over
    ``layout`` when it has a mesh (``shardings``: the state's; the metrics come back replicated). With the seeds
    alone sharded, the vmapped chunk runs per device under ``shard_map`` (:func:`~jaxmec.experiment.devices.
    seed_local`: no collective inside the chunk); with envs sharded, XLA's SPMD partitioner splits the global
    program."""
    inner = algo.make_chunk(k)

    def counted(state: Any, params: Any) -> Any:
        TRACE_COUNTS[f"{label}:k{k}"] += 1  # runs once per trace, not per call
        return inner(state, params)

    fn = jax.vmap(counted, in_axes=(0, params_axes), axis_name=SEED_AXIS)
    donate_argnums = (0,) if donate else ()
    if layout.mesh is None:
        return jax.jit(fn, donate_argnums=donate_argnums)
    if shardings is None:
        raise ValueError("jit_chunk: a sharded layout needs the state's shardings")
    rep = devices.replicated(layout)
    local = devices.seed_local(fn, layout, shardings, params_axes)
    return jax.jit(
        fn if local is None else local,
        in_shardings=(shardings, rep),
        out_shardings=(shardings, rep),
        donate_argnums=donate_argnums,
    )


def target_update(schedule: Schedule, start_update: int) -> int:
    """The update the loop stops at: the run's end, or ``stop_after`` updates after ``start_update``."""
    total = schedule.num_updates
    return total if schedule.stop_after is None else min(total, start_update + schedule.stop_after)


def chunk_size(schedule: Schedule, u: int, target: int) -> int:
    """Updates of the chunk that starts at update ``u``: ``updates_per_chunk``, cut at the next checkpoint
    and at ``target``."""
    k = schedule.updates_per_chunk
    if schedule.checkpoint_every:
        k = min(k, schedule.checkpoint_every - u % schedule.checkpoint_every)
    return min(k, target - u)


def replica_slice(tree: Any, i: int, num_seeds: int) -> Any:
    """Run ``i``'s replicas ``[i * S, (i + 1) * S)`` of a stacked state."""
    return jax.tree.map(lambda x: x[i * num_seeds : (i + 1) * num_seeds], tree)


def concat_replicas(states: Sequence[Any]) -> Any:
    """Runs' states stacked along the replica axis (the inverse of :func:`replica_slice`)."""
    return states[0] if len(states) == 1 else jax.tree.map(lambda *xs: jnp.concatenate(xs, axis=0), *states)


def resume_point(dirs: Sequence[Path], abstract_state: Any, move_corrupt: bool) -> tuple[int, list[Any]] | None:
    """``(update, [state per run])`` of the newest checkpoint that every run folder has and restores.

    A run's checkpoint that fails to restore is moved aside (:func:`jaxmec.experiment.rundir.restore_latest_good`)
    and every run retries at the older step. None when the runs share no restorable checkpoint.
    """
    steps = sorted(set.intersection(*(set(rundir.checkpoint_steps(d)) for d in dirs))) if dirs else []
    while steps:
        states: list[Any] = []
        for d in dirs:
            got = rundir.restore_latest_good(d, abstract_state, steps, move_corrupt=move_corrupt)
            if got is None:
                return None
            if got[1] != steps[-1]:  # this run's newer checkpoint was corrupt: all runs retry at the older one
                steps = [s for s in steps if s <= got[1]]
                break
            states.append(got[0])
        else:
            return steps[-1], states
    return None


def _rows(
    metrics: dict[str, np.ndarray], names: Sequence[str], u: int, k: int, steps_per_update: int, sps: float, wall: float
) -> list[dict[str, Any]]:
    """Rows of one run for a chunk: ``metrics[name]`` is ``[S, k]``."""
    seeds = next(iter(metrics.values())).shape[0]
    out = []
    for i in range(k):
        for s in range(seeds):
            row: dict[str, Any] = {"update": u + i + 1, "seed": s, "env_steps": (u + i + 1) * steps_per_update}
            row.update({name: float(metrics[name][s, i]) for name in names})
            row["sps"] = sps
            row["wall_time_s"] = wall
            out.append(row)
    return out


def train_loop(
    algo: Algorithm,
    runs: list[RunState],
    state: Any,
    env_params: Any,
    schedule: Schedule,
    num_seeds: int,
    start_update: int,
    info: dict[str, Any],
    params_axes: Any = None,
    layout: devices.Layout = devices.SINGLE,
    shardings: Any = None,
    progress: bool = True,
    desc: str | None = None,
    label: str = "train",
    compiled: dict[int, Any] | None = None,
) -> LoopResult:
    """Train ``runs`` (stacked in ``state``) from ``start_update``; see the module docstring.

    ``compiled``: chunk programs already compiled, by chunk size (:func:`jit_chunk` of the same arguments,
    compiled ahead of time; ``jaxmec train`` compiles its first chunk beside the initial state).

    ``info``: the facts written to each run's ``run.json`` (its ``status`` and ``updates_done`` are
    kept current). A diverged run gets ``status = "failed"`` and an ``error`` message; the caller
    decides whether that is an error (``jaxmec train``) or a cell's result (``jaxmec sweep``).
    """
    primary = devices.is_primary()
    multi = jax.process_count() > 1
    sharded = layout.mesh is not None
    n_runs = len(runs)
    if n_runs > 1 and sharded:
        raise ValueError("train_loop: several runs in one program need the single-device layout")
    columns = csv_columns(algo.metric_names)
    total = schedule.num_updates
    target = target_update(schedule, start_update)
    wall_offset = float(runs[0].rows[-1].get("wall_time_s") or 0.0) if runs[0].rows else 0.0

    def write_info(r: RunState, **extra: Any) -> None:
        info_r = {**info, "status": r.status, **extra}
        if r.error:
            info_r["error"] = r.error
        if primary:
            rundir.write_run_info(r.out_dir, info_r)

    for r in runs:
        write_info(r)
    mngrs = [rundir.checkpoint_manager(r.out_dir, schedule.keep_checkpoints) for r in runs]
    chunks: dict[int, Any] = dict(compiled or {})
    last_saved = start_update if start_update else -1
    watched = [{k for k in algo.loss_names if any(row.get(k) is not None for row in r.rows)} for r in runs]
    check_params = algo.policy_params(state) is not state and algo.policy_params(state) is not None
    fault_at = guards.fault_nan_update()

    def save(step: int) -> None:
        nonlocal last_saved
        for i, r in enumerate(runs):
            if not r.active:
                continue
            if primary:
                rundir.write_metrics(r.out_dir, r.rows, columns)  # first: a checkpoint always has its rows
            if step not in mngrs[i].all_steps():
                part = state if n_runs == 1 else replica_slice(state, i, num_seeds)
                mngrs[i].save(step, args=ocp.args.StandardSave(part))
        for m in mngrs:
            m.wait_until_finished()
        last_saved = step

    def diverged(i: int, u: int, k: int, bad: tuple[int, str]) -> None:
        idx, what = bad
        where = f"update {u + idx + 1}" if what != "parameters" else f"updates {u + 1}-{u + k}"
        ckpt = (
            f"the last good checkpoint, checkpoints/{last_saved} (update {last_saved}), is kept"
            if last_saved > 0
            else "no checkpoint had been written yet"
        )
        r = runs[i]
        r.active, r.status = False, "failed"
        r.error = (
            f"training diverged: non-finite {what} at {where}; {ckpt}; nothing of that chunk was saved. "
            f"Lower ppo.lr, ppo.reward_scale or ppo.max_grad_norm (a new run), or resume with --resume "
            f"after fixing the cause"
        )
        if primary:
            rundir.write_metrics(r.out_dir, r.rows, columns)
        write_info(r, updates_done=u)

    bar = tqdm(
        total=total, initial=start_update, disable=not (progress and primary), unit="upd", dynamic_ncols=True, desc=desc
    )
    t_start = time.perf_counter()
    last_flush = t_start
    u = start_update
    stopper = guards.StopOnSignal()
    agreed: list[int | None] = [None]  # multi-host: the signal all processes agreed on after a chunk

    def stop_sig() -> int | None:
        return agreed[0] if multi else stopper.signum

    try:
        with stopper:
            while u < target and stop_sig() is None and any(r.active for r in runs):
                k = chunk_size(schedule, u, target)
                if fault_at is not None and u < fault_at <= u + k:
                    state = guards.poison_params(state)
                    if sharded:
                        state = jax.device_put(state, shardings)
                if k not in chunks:
                    chunks[k] = jit_chunk(algo, k, layout, shardings, params_axes, label)
                t0 = time.perf_counter()
                state, metrics = chunks[k](state, env_params)
                metrics = jax.device_get(metrics)
                sps = k * algo.steps_per_update * n_runs * num_seeds / (time.perf_counter() - t0)
                wall = wall_offset + time.perf_counter() - t_start
                for i, r in enumerate(runs):
                    if not r.active:
                        continue
                    m = {name: np.asarray(v).reshape(n_runs, num_seeds, k)[i] for name, v in metrics.items()}
                    bad = guards.first_bad_update(m, watched[i], algo.loss_names, k)
                    if bad is None and check_params:
                        pp = algo.policy_params(state if n_runs == 1 else replica_slice(state, i, num_seeds))
                        if (not devices.all_finite(pp, layout)) if sharded else guards.nonfinite(pp):
                            bad = (0, "parameters")
                    if bad is not None:
                        diverged(i, u, k, bad)
                        continue
                    new = _rows(m, algo.metric_names, u, k, algo.steps_per_update, sps, wall)
                    r.rows += new
                    r.tracker.log_rows(new)
                    watched[i] |= {n for n in algo.loss_names if np.isfinite(m[n]).any()}
                u += k
                last = [row for r in runs if r.active for row in r.rows[-num_seeds:]]
                rets = [row["episode_return"] for row in last if math.isfinite(row["episode_return"])]
                mos = np.nanmean([row["mean_mos"] for row in last] or [np.nan])
                bar.set_postfix(
                    sps=f"{sps:,.0f}", mos=f"{mos:.3f}", ret=f"{np.mean(rets):.2f}" if rets else "-", refresh=False
                )
                bar.update(k)
                if (schedule.checkpoint_every and u % schedule.checkpoint_every == 0) or u == target:
                    save(u)
                    last_flush = time.perf_counter()
                elif time.perf_counter() - last_flush > METRICS_FLUSH_S:
                    if primary:
                        for r in runs:
                            if r.active:
                                rundir.write_metrics(r.out_dir, r.rows, columns)
                    last_flush = time.perf_counter()
                if multi:  # a signal to any process stops all of them at the same update
                    agreed[0] = devices.any_process(stopper.signum or 0) or None
            if stop_sig() is not None and u != last_saved and any(r.active for r in runs):
                save(u)
    finally:
        bar.close()
        for m in mngrs:
            m.close()
        for r in runs:
            r.tracker.close()
    signum = stop_sig()
    for r in runs:
        if r.active:
            r.status = "finished" if u >= total else ("interrupted" if signum is not None else "stopped")
            write_info(r, updates_done=u)
    return LoopResult(updates=u, wall_time_s=wall_offset + time.perf_counter() - t_start, signum=signum, runs=runs)
