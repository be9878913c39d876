"""The thin Python loop around jitted training chunks.

``run(cfg, out_dir)``: builds the env and the algorithm, then repeatedly calls
one jitted, seed-vmapped chunk of ``updates_per_chunk`` updates, and between
chunks: updates the tqdm bar (env-steps/s, mean MOS, episode return), writes
``metrics.jsonl`` / ``metrics.csv`` (one row per update and seed), and saves
orbax checkpoints of the *whole* state (parameters, optimiser state, env
states, observations, PRNG keys, update counters) every ``checkpoint_every``
updates. ``resume=True`` restores the latest checkpoint and continues; the
result equals an uninterrupted run (tests/test_train_cli.py checks it).

Run directory layout::

    OUT/config.json       resolved TrainConfig (written first, atomically)
    OUT/run.json          facts: algorithm description, versions, num_updates, status
    OUT/metrics.jsonl     one JSON object per (update, seed)
    OUT/metrics.csv       the same as CSV
    OUT/checkpoints/<update>/   orbax checkpoints (latest ``keep_checkpoints``)
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
import platform
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import ConfigError, JaxmecError
from jaxmec.train_config import TrainConfig, load_json, save_json, to_dict

#: CSV columns (in order); every row also has them in metrics.jsonl.
CSV_COLUMNS: tuple[str, ...] = (
    "update",
    "seed",
    "env_steps",
    "episode_return",
    "episodes_finished",
    "mean_mos",
    "offloading_rate",
    "uavs_offloading",
    "outage_share",
    "policy_loss",
    "value_loss",
    "entropy",
    "approx_kl",
    "sps",
    "wall_time_s",
)

#: Seconds between rewrites of the metrics files (and always at checkpoints / the end).
METRICS_FLUSH_S: float = 5.0


# ----------------------------------------------------------------------------- files
def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder + rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _json_value(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def write_metrics(out_dir: Path, rows: list[dict[str, Any]]) -> None:
    """Rewrite ``metrics.jsonl`` and ``metrics.csv`` atomically from ``rows``."""
    lines = [json.dumps({k: _json_value(v) for k, v in r.items()}) for r in rows]
    atomic_write_text(out_dir / "metrics.jsonl", "".join(line + "\n" for line in lines))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(CSV_COLUMNS), extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in CSV_COLUMNS})
    atomic_write_text(out_dir / "metrics.csv", buf.getvalue())


def read_metrics(out_dir: Path) -> list[dict[str, Any]]:
    """Rows of ``metrics.jsonl`` (``None`` for missing/NaN values); [] if absent."""
    p = Path(out_dir) / "metrics.jsonl"
    if not p.is_file():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]


# ----------------------------------------------------------------------------- env
_SEED_AXIS_FIELDS = ("positions", "present", "speeds", "vehicle_ids", "block_density", "overflow")


def load_trace(scenario: str) -> Any:
    """The trace bank of a scenario: shipped name, ``.npz`` path, or ``synthetic``."""
    if scenario == "synthetic" or scenario.startswith("synthetic:"):
        from jaxmec.traces.synthetic import make_synthetic_trace

        seed = int(scenario.split(":", 1)[1]) if ":" in scenario else 0
        return make_synthetic_trace(seed, num_seeds=4, num_frames=240)
    from jaxmec.traces import load

    return load(scenario)


def split_trace(bank: Any, held_out: int) -> tuple[Any, Any]:
    """``(train_bank, eval_bank)``: the last ``held_out`` trace seeds are held out.

    With ``held_out == 0`` or a bank of ``<= held_out`` seeds, both are the full
    bank (evaluation then differs from training only in start frames).
    """
    s = bank.num_seeds
    if held_out <= 0 or s <= held_out:
        return bank, bank

    def sub(idx: slice) -> Any:
        return bank.replace(**{f: np.asarray(getattr(bank, f))[idx] for f in _SEED_AXIS_FIELDS})

    return sub(slice(0, s - held_out)), sub(slice(s - held_out, s))


def build_env(cfg: TrainConfig, split: str = "train", trace: Any = None) -> tuple[Any, Any]:
    """``(env, env_params)`` for the training (or held-out ``eval``) trace seeds."""
    import jax

    from jaxmec.env import EnvConfig, UAVMecEnv

    bank = trace if trace is not None else load_trace(cfg.scenario)
    train_bank, eval_bank = split_trace(bank, cfg.eval_trace_seeds)
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in cfg.env.items()}
    try:
        env_cfg = EnvConfig(num_uavs=cfg.num_uavs, **kw)
    except TypeError as exc:
        raise ConfigError(f"env: {exc} (see jaxmec.env_params.EnvConfig)") from exc
    except ConfigError as exc:
        raise ConfigError(f"env.{exc}") from exc
    env = UAVMecEnv(env_cfg, train_bank if split == "train" else eval_bank)
    try:
        params = env.default_params(**cfg.env_params)
    except TypeError as exc:
        raise ConfigError(f"env_params: {exc}") from exc
    except ConfigError as exc:
        raise ConfigError(f"env_params.{exc}") from exc
    return env, jax.device_put(params)


# ----------------------------------------------------------------------------- run
def versions() -> dict[str, str]:
    """Versions of the stack (for run.json and benchmarks)."""
    import flax
    import jax
    import optax

    return {
        "python": sys.version.split()[0],
        "jax": jax.__version__,
        "flax": flax.__version__,
        "optax": optax.__version__,
        "numpy": np.__version__,
        "platform": platform.platform(),
        "machine": platform.machine(),
        "cpu_count": str(os.cpu_count()),
    }


def prepare_run_dir(out_dir: Path, cfg: TrainConfig, resume: bool, overwrite: bool) -> TrainConfig:
    """Create/validate the run directory; returns the config to use.

    New run: refuses a non-empty directory unless ``overwrite``. Resume: the
    saved config is used; ``cfg`` must equal it (ConfigError listing the
    differing fields otherwise).
    """
    out_dir = Path(out_dir)
    if resume:
        saved = load_json(out_dir / "config.json")
        a, b = to_dict(saved), to_dict(cfg)
        diff = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        if diff:
            raise ConfigError(
                f"--resume: the configuration differs from the run's saved config.json in "
                f"{', '.join(diff)}; resume continues the saved configuration unchanged"
            )
        return saved
    if out_dir.exists() and any(out_dir.iterdir()):
        if not overwrite:
            raise JaxmecError(
                f"{out_dir}: run directory exists and is not empty; pass --overwrite to replace "
                f"it or --resume to continue it"
            )
        shutil.rmtree(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    save_json(cfg, out_dir / "config.json")
    return cfg


def _checkpoint_manager(out_dir: Path, keep: int) -> Any:
    import orbax.checkpoint as ocp

    opts = ocp.CheckpointManagerOptions(max_to_keep=keep, create=True)
    return ocp.CheckpointManager((Path(out_dir) / "checkpoints").absolute(), options=opts)


def restore_state(out_dir: Path, abstract_state: Any, step: int | None = None) -> tuple[Any, int]:
    """Restore the latest (or ``step``) checkpoint into the structure of ``abstract_state``."""
    import orbax.checkpoint as ocp

    mngr = _checkpoint_manager(out_dir, 1000)
    step = mngr.latest_step() if step is None else step
    if step is None:
        raise JaxmecError(f"{out_dir}: no checkpoint to restore")
    state = mngr.restore(step, args=ocp.args.StandardRestore(abstract_state))
    mngr.close()
    return state, int(step)


def make_algorithm(cfg: TrainConfig, env: Any, env_params: Any) -> Any:
    """The registered algorithm of ``cfg.algo``."""
    from jaxmec import algorithms

    return algorithms.get(cfg.algo)(cfg, env, env_params)


def init_states(cfg: TrainConfig, algo: Any, env_params: Any) -> Any:
    """Initial states of all seeds (leading axis ``num_seeds``)."""
    import jax

    keys = jax.random.split(jax.random.PRNGKey(cfg.seed), cfg.num_seeds)
    return jax.jit(jax.vmap(algo.init, in_axes=(0, None)))(keys, env_params)


def run(
    cfg: TrainConfig,
    out_dir: str | Path,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict[str, Any]:
    """Train (or continue) a run in ``out_dir``; returns a summary dict.

    ``stop_after``: stop after this many updates *in this call* (a checkpoint is
    written there), e.g. to split a run across sessions; ``--resume`` continues.
    """
    import jax
    import orbax.checkpoint as ocp
    from tqdm import tqdm

    from jaxmec.algorithms import SEED_AXIS

    out_dir = Path(out_dir)
    cfg = prepare_run_dir(out_dir, cfg, resume, overwrite)
    env, env_params = build_env(cfg, "train")
    algo = make_algorithm(cfg, env, env_params)
    total = algo.num_updates
    state = init_states(cfg, algo, env_params)
    rows: list[dict[str, Any]] = []
    done_updates = 0
    wall_offset = 0.0
    if resume:
        abstract = jax.tree.map(ocp.utils.to_shape_dtype_struct, state)
        try:
            state, done_updates = restore_state(out_dir, abstract)
        except JaxmecError:
            done_updates = 0  # crashed before the first checkpoint: start over
        rows = [r for r in read_metrics(out_dir) if int(r["update"]) <= done_updates]
        if rows:
            wall_offset = float(rows[-1].get("wall_time_s") or 0.0)
    run_info = {
        "algo": algo.name,
        "describe": algo.describe,
        "num_updates": total,
        "steps_per_update": algo.steps_per_update,
        "num_agents": env.num_agents,
        "num_actions": env.num_actions,
        "versions": versions(),
        "status": "running",
    }
    atomic_write_text(out_dir / "run.json", json.dumps(run_info, indent=2) + "\n")

    mngr = _checkpoint_manager(out_dir, cfg.keep_checkpoints)
    chunks: dict[int, Any] = {}

    def get_chunk(k: int) -> Any:
        if k not in chunks:
            fn = jax.vmap(algo.make_chunk(k), in_axes=(0, None), axis_name=SEED_AXIS)
            chunks[k] = jax.jit(fn, donate_argnums=(0,))
        return chunks[k]

    def save(step: int) -> None:
        mngr.save(step, args=ocp.args.StandardSave(state))
        mngr.wait_until_finished()
        write_metrics(out_dir, rows)

    target = total if stop_after is None else min(total, done_updates + stop_after)
    bar = tqdm(
        total=total, initial=done_updates, disable=not progress, unit="upd", dynamic_ncols=True
    )
    t_start = time.perf_counter()
    last_flush = t_start
    u = done_updates
    try:
        while u < target:
            k = cfg.updates_per_chunk
            if cfg.checkpoint_every:
                k = min(k, cfg.checkpoint_every - u % cfg.checkpoint_every)
            k = min(k, target - u)
            t0 = time.perf_counter()
            state, metrics = get_chunk(k)(state, env_params)
            metrics = jax.device_get(metrics)
            dt = time.perf_counter() - t0
            sps = k * algo.steps_per_update * cfg.num_seeds / dt
            wall = wall_offset + time.perf_counter() - t_start
            for i in range(k):
                for s in range(cfg.num_seeds):
                    row: dict[str, Any] = {
                        "update": u + i + 1,
                        "seed": s,
                        "env_steps": (u + i + 1) * algo.steps_per_update,
                    }
                    for name, v in metrics.items():
                        row[name] = float(np.asarray(v)[s, i])
                    row["sps"] = sps
                    row["wall_time_s"] = wall
                    rows.append(row)
            u += k
            last = rows[-cfg.num_seeds :]
            mos = np.nanmean([r["mean_mos"] for r in last])
            rets = [r["episode_return"] for r in last if math.isfinite(r["episode_return"])]
            bar.set_postfix(
                sps=f"{sps:,.0f}",
                mos=f"{mos:.3f}",
                ret=f"{np.mean(rets):.2f}" if rets else "-",
                refresh=False,
            )
            bar.update(k)
            if (cfg.checkpoint_every and u % cfg.checkpoint_every == 0) or u == target:
                save(u)
                last_flush = time.perf_counter()
            elif time.perf_counter() - last_flush > METRICS_FLUSH_S:
                write_metrics(out_dir, rows)
                last_flush = time.perf_counter()
    finally:
        bar.close()
        mngr.close()
    run_info["status"] = "finished" if u >= total else "stopped"
    run_info["updates_done"] = u
    atomic_write_text(out_dir / "run.json", json.dumps(run_info, indent=2) + "\n")
    last = rows[-cfg.num_seeds :] if rows else []
    return {
        "out_dir": str(out_dir),
        "updates": u,
        "num_updates": total,
        "mean_mos": float(np.nanmean([r["mean_mos"] for r in last])) if last else float("nan"),
        "wall_time_s": rows[-1]["wall_time_s"] if rows else 0.0,
    }
