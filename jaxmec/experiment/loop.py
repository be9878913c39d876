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
import functools
import math
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp
from tqdm import tqdm

from jaxmec.agents.base import SEED_AXIS, Algorithm
from jaxmec.errors import StorageError
from jaxmec.experiment import devices, guards, rundir, storage, trackers
from jaxmec.experiment.rundir import csv_columns
from jaxmec.sim.params import EnvParams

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


class _Loop:
    """The Python side of :func:`train_loop`: the runs' rows, checkpoints, divergence checks and progress bar."""

    def __init__(
        self,
        algo: Algorithm,
        runs: list[RunState],
        state: Any,
        schedule: Schedule,
        num_seeds: int,
        info: dict[str, Any],
        layout: devices.Layout,
        start_update: int,
    ) -> None:
        self.algo, self.runs, self.state, self.schedule = algo, runs, state, schedule
        self.num_seeds, self.info, self.layout = num_seeds, info, layout
        self.primary = devices.is_primary()
        self.sharded = layout.mesh is not None
        self.columns = csv_columns(algo.metric_names)
        self.wall_offset = float(runs[0].rows[-1].get("wall_time_s") or 0.0) if runs[0].rows else 0.0
        self.last_saved = start_update if start_update else -1
        self.watched = [{k for k in algo.loss_names if any(row.get(k) is not None for row in r.rows)} for r in runs]
        params = algo.policy_params(state)
        self.check_params = params is not state and params is not None
        self.mngrs = [rundir.checkpoint_manager(r.out_dir, schedule.keep_checkpoints) for r in runs]
        self.checkpoint_bytes = storage.state_bytes(state) // len(runs)
        for r in runs:
            self.write_info(r)

    def write_info(self, r: RunState, **extra: Any) -> None:
        """Rewrite ``r``'s ``run.json``: the loop's facts, its status and error, and ``extra``."""
        info_r = {**self.info, "status": r.status, **extra}
        if r.error:
            info_r["error"] = r.error
        if self.primary:
            rundir.write_run_info(r.out_dir, info_r)

    def run_slice(self, i: int) -> Any:
        """Run ``i``'s part of the stacked state."""
        return self.state if len(self.runs) == 1 else replica_slice(self.state, i, self.num_seeds)

    def flush(self, r: RunState) -> None:
        """Rewrite ``r``'s metrics files."""
        if self.primary:
            self.guarded(r.out_dir / "metrics.jsonl", lambda: rundir.write_metrics(r.out_dir, r.rows, self.columns))

    def flush_active(self) -> None:
        """Rewrite the metrics files of every active run."""
        for r in self.runs:
            if r.active:
                self.flush(r)

    def _save(self, i: int, step: int, part: Any) -> None:
        """Write checkpoint ``step`` of run ``i`` (its state slice ``part``)."""
        self.mngrs[i].save(step, args=ocp.args.StandardSave(part))

    def guarded(self, path: Path, write: Callable[[], None]) -> None:
        """``write()``; a write the storage refuses (no space, a quota, an unwritable folder) becomes one
        `StorageError` naming ``path``, after the unfinished checkpoints and temporary files are removed."""
        try:
            write()
        except StorageError:
            raise
        except Exception as exc:
            cause = storage.storage_cause(exc)
            if cause is None:
                raise
            for r in self.runs:
                storage.remove_unfinished_checkpoints(r.out_dir)
                rundir.remove_stale_temps(r.out_dir)
            raise storage.storage_error(path, cause, self.checkpoint_bytes, self.last_saved) from exc

    def chunk(self, fn: Any, env_params: EnvParams, u: int, k: int, t_start: float) -> float:
        """Run the compiled chunk ``fn`` of updates ``u + 1 .. u + k`` and record its rows; its env-steps/s."""
        t0 = time.perf_counter()
        self.state, metrics = fn(self.state, env_params)
        metrics = jax.device_get(metrics)
        sps = k * self.algo.steps_per_update * len(self.runs) * self.num_seeds / (time.perf_counter() - t0)
        self.record(metrics, u, k, sps, self.wall_offset + time.perf_counter() - t_start)
        return sps

    def save(self, step: int) -> None:
        """Checkpoint every active run at ``step``, its metrics first (a checkpoint always has its rows)."""
        for i, r in enumerate(self.runs):
            if not r.active:
                continue
            self.flush(r)
            if step not in self.mngrs[i].all_steps():
                part = self.run_slice(i)
                path = r.out_dir / "checkpoints" / str(step)
                self.guarded(path, functools.partial(self._save, i, step, part))
        for r, m in zip(self.runs, self.mngrs, strict=True):
            self.guarded(r.out_dir / "checkpoints" / str(step), m.wait_until_finished)
        self.last_saved = step

    def diverged(self, i: int, u: int, k: int, bad: tuple[int, str]) -> None:
        """Stop run ``i``: a non-finite ``bad`` in the chunk of updates ``u + 1 .. u + k``; its rows are kept."""
        idx, what = bad
        where = f"update {u + idx + 1}" if what != "parameters" else f"updates {u + 1}-{u + k}"
        last = self.last_saved
        ckpt = (
            f"the last good checkpoint, checkpoints/{last} (update {last}), is kept"
            if last > 0
            else "no checkpoint had been written yet"
        )
        r = self.runs[i]
        r.active, r.status = False, "failed"
        r.error = (
            f"training diverged: non-finite {what} at {where}; {ckpt}; nothing of that chunk was saved. "
            f"Lower ppo.lr, ppo.reward_scale or ppo.max_grad_norm (a new run), or resume with --resume "
            f"after fixing the cause"
        )
        self.flush(r)
        self.write_info(r, updates_done=u)

    def first_bad(self, i: int, m: dict[str, np.ndarray], k: int) -> tuple[int, str] | None:
        """The first non-finite watched loss of run ``i``'s chunk metrics ``m``, or its non-finite parameters."""
        bad = guards.first_bad_update(m, self.watched[i], self.algo.loss_names, k)
        if bad is None and self.check_params:
            pp = self.algo.policy_params(self.run_slice(i))
            if (not devices.all_finite(pp, self.layout)) if self.sharded else guards.nonfinite(pp):
                bad = (0, "parameters")
        return bad

    def record(self, metrics: dict[str, Any], u: int, k: int, sps: float, wall: float) -> None:
        """Append each active run's rows of the chunk of updates ``u + 1 .. u + k`` (or stop a diverged run)."""
        n_runs = len(self.runs)
        for i, r in enumerate(self.runs):
            if not r.active:
                continue
            m = {name: np.asarray(v).reshape(n_runs, self.num_seeds, k)[i] for name, v in metrics.items()}
            bad = self.first_bad(i, m, k)
            if bad is not None:
                self.diverged(i, u, k, bad)
                continue
            new = _rows(m, self.algo.metric_names, u, k, self.algo.steps_per_update, sps, wall)
            r.rows += new
            r.tracker.log_rows(new)
            self.watched[i] |= {n for n in self.algo.loss_names if np.isfinite(m[n]).any()}

    def postfix(self, sps: float) -> dict[str, str]:
        """The progress bar's figures: throughput, and the last rows' mean MOS and episode return."""
        last = [row for r in self.runs if r.active for row in r.rows[-self.num_seeds :]]
        rets = [row["episode_return"] for row in last if math.isfinite(row["episode_return"])]
        mos = np.nanmean([row["mean_mos"] for row in last] or [np.nan])
        return {"sps": f"{sps:,.0f}", "mos": f"{mos:.3f}", "ret": f"{np.mean(rets):.2f}" if rets else "-"}

    def close(self) -> None:
        """Close the checkpoint managers and the trackers (however the loop ended; a storage failure there is
        the one already reported)."""
        for m in self.mngrs:
            try:
                m.close()
            except Exception as exc:
                if storage.storage_cause(exc) is None:
                    raise
        for r in self.runs:
            r.tracker.close()

    def persist(self, u: int, target: int, last_flush: float) -> float:
        """After the chunk that ends at update ``u``: a checkpoint when one is due (every ``checkpoint_every``
        updates, and at ``target``), else the metrics flushed once :data:`METRICS_FLUSH_S` have passed since
        ``last_flush``; returns the time of the last write."""
        every = self.schedule.checkpoint_every
        if (every and u % every == 0) or u == target:
            self.save(u)
            return time.perf_counter()
        if time.perf_counter() - last_flush > METRICS_FLUSH_S:
            self.flush_active()
            return time.perf_counter()
        return last_flush

    def finish(self, u: int, signum: int | None) -> None:
        """Each active run's final status in its ``run.json``."""
        for r in self.runs:
            if r.active:
                total = self.schedule.num_updates
                r.status = "finished" if u >= total else ("interrupted" if signum is not None else "stopped")
                self.write_info(r, updates_done=u)


def _progress_bar(schedule: Schedule, start_update: int, enabled: bool, desc: str | None) -> tqdm:
    """The updates' progress bar (off unless ``enabled``)."""
    return tqdm(
        total=schedule.num_updates,
        initial=start_update,
        disable=not enabled,
        unit="upd",
        dynamic_ncols=True,
        desc=desc,
    )


def train_loop(
    algo: Algorithm,
    runs: list[RunState],
    state: Any,
    env_params: EnvParams,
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
    if len(runs) > 1 and layout.mesh is not None:
        raise ValueError("train_loop: several runs in one program need the single-device layout")
    lp = _Loop(algo, runs, state, schedule, num_seeds, info, layout, start_update)
    chunks: dict[int, Any] = dict(compiled or {})
    target = target_update(schedule, start_update)
    bar = _progress_bar(schedule, start_update, progress and lp.primary, desc)
    t_start = last_flush = time.perf_counter()
    u = start_update
    stopper = guards.StopOnSignal()
    multi = jax.process_count() > 1
    agreed: int | None = None  # multi-host: the signal all processes agreed on after a chunk

    def stop_sig() -> int | None:
        return agreed if multi else stopper.signum

    try:
        with stopper:
            while u < target and stop_sig() is None and any(r.active for r in runs):
                k = chunk_size(schedule, u, target)
                if k not in chunks:
                    chunks[k] = jit_chunk(algo, k, layout, shardings, params_axes, label)
                sps = lp.chunk(chunks[k], env_params, u, k, t_start)
                u += k
                bar.set_postfix(**lp.postfix(sps), refresh=False)
                bar.update(k)
                last_flush = lp.persist(u, target, last_flush)
                if multi:  # a signal to any process stops all of them at the same update
                    agreed = devices.any_process(stopper.signum or 0) or None
            if stop_sig() is not None and u != lp.last_saved and any(r.active for r in runs):
                lp.save(u)
    finally:
        bar.close()
        lp.close()
    lp.finish(u, stop_sig())
    wall = lp.wall_offset + time.perf_counter() - t_start
    return LoopResult(updates=u, wall_time_s=wall, signum=stop_sig(), runs=runs)
