"""``--backend ray`` (:mod:`jaxmec.experiment.ray_backend`): a sweep and a reproduction run as Ray tasks give
the local backend's numbers and resume as it does; task flags, failures, Ctrl-C, a missing ``ray``."""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import os
import shutil
import signal
import socket
import sys
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pytest

from jaxmec import extras
from jaxmec.commands import BACKENDS as CLI_BACKENDS
from jaxmec.commands import main
from jaxmec.errors import ConfigError
from jaxmec.experiment import guards, ray_backend
from jaxmec.experiment.config import train_config
from jaxmec.experiment.reproduce import run as reproduce_run
from jaxmec.experiment.reproduce.collect import CURVE_FIELDS, EVAL_FIELDS, read_csv
from jaxmec.experiment.reproduce.profiles import QUICK, make_jobs

#: The tasks' (and this process's) XLA flags: no optimisation passes (they cost more than they save on these
#: tiny programs) and one host device, as every Ray task has.
FLAGS = "--xla_backend_optimization_level=0 --xla_force_host_platform_device_count=1"
#: A tiny sweep (synthetic trace, 2 UAVs, 2 envs x 5 slots, 3 updates, 2 seeds): 4 cells in 2 groups (programs).
SWEEP = """\
[base]
scenario = "synthetic"
num_seeds = 2
total_steps = 40
updates_per_chunk = 2
checkpoint_every = 2
[base.ppo]
num_envs = 2
num_steps = 5
num_minibatches = 1
update_epochs = 1
[base.env]
episode_slots = 6
num_uavs = 2

[grid]
algo = ["qlearning", "static"]
"env_params.uav_power_w" = [0.5, 2.0]

[sweep]
eval_episodes = 2
"""
#: A tiny reproduction: one map, N = 1, the global information case, Q-learning (which evaluates the references
#: and the oracle) and the static policy as "learners"; 2 updates (of 8 envs x one 40-slot episode) each, a
#: checkpoint after each.
TINY = dataclasses.replace(
    QUICK,
    information=("global",),
    maps=("grid10",),
    reward_maps=(),
    learners=("qlearning", "static"),
    curve_uavs=1,
    uav_counts=(1,),
    episodes=16,
    overrides=(*QUICK.overrides, ("updates_per_chunk", 1), ("checkpoint_every", 1)),
)
LEARNING = ("mean_mos", "episode_return", "offloading_rate")
WALL_COLUMNS = ("train_wall_time_s", "eval_time_s")


@pytest.fixture(scope="module")
def ray_cluster() -> Any:
    """A local Ray of 2 CPUs; its workers inherit this environment, so they and this process share the
    session's persistent compilation cache (tests/conftest.py), and a Ray run compiles nothing that the local
    run compiled."""
    ray = pytest.importorskip("ray")
    assert os.environ.get("JAX_COMPILATION_CACHE_DIR"), "tests/conftest.py sets the session's cache"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XLA_FLAGS", FLAGS)
        ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # for wait_for_signal below
        # Start the cluster as from a terminal: Python's default SIGINT handler in this process, so Ray's
        # processes inherit SIG_DFL. A pytest worker may run with SIGINT ignored; Ray's workers then inherit
        # SIG_IGN and the SIGINT of `ray.cancel` fails the task ("'Handlers' object is not callable").
        found = signal.signal(signal.SIGINT, signal.default_int_handler)
        try:
            ray.init(address="local", num_cpus=2, include_dashboard=False, logging_level=logging.WARNING)
        finally:
            signal.signal(signal.SIGINT, found)
        try:
            yield ray
        finally:
            ray.shutdown()
            ray.cloudpickle.unregister_pickle_by_value(sys.modules[__name__])


def wait_for_signal(limit_s: float, ready: Path) -> int | None:
    """A stand-in for the training loop (run as a Ray task): wait under StopOnSignal; the signal it got.
    ``ready`` is created once the handler is installed."""
    with guards.StopOnSignal() as stop:
        ready.touch()
        t0 = time.monotonic()
        while stop.signum is None and time.monotonic() - t0 < limit_s:
            time.sleep(0.02)
    return stop.signum


def _jobs(out: Path) -> dict:
    return json.loads((out / "sweep.json").read_text())


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _assert_same_rows(a: list[dict], b: list[dict]) -> None:
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    for ra, rb in zip(a, b, strict=True):
        for col in LEARNING:
            np.testing.assert_allclose(rb[col], ra[col], rtol=1e-5, atol=1e-6, err_msg=col)


def _number_or_text(v: str) -> float | str:
    try:
        return float(v)
    except ValueError:
        return v


def _results_without_times(out: Path) -> tuple[list[dict], list[str]]:
    """results.csv rows (numbers as floats) and results.md lines without the wall-time columns."""
    with (out / "results.csv").open() as f:
        rows = [{k: _number_or_text(v) for k, v in r.items() if k not in WALL_COLUMNS} for r in csv.DictReader(f)]
    md = [ln.rsplit("|", 3)[0] if ln.startswith("| c") else ln for ln in (out / "results.md").read_text().splitlines()]
    return rows, md


def _assert_same_results(got: Path, want: Path) -> None:
    """The same tables; the CSV's numbers to float32 precision (a Ray worker and this pytest process may
    compile with different XLA options, e.g. another test's flags in the same xdist worker: last-ulp
    differences), everything else exactly."""
    (rows_a, md_a), (rows_b, md_b) = _results_without_times(got), _results_without_times(want)
    assert md_a == md_b
    assert [list(r) for r in rows_a] == [list(r) for r in rows_b]
    for ra, rb in zip(rows_a, rows_b, strict=True):
        for k, va in ra.items():
            if isinstance(va, float) and isinstance(rb[k], float):
                assert va == pytest.approx(rb[k], rel=1e-5, abs=1e-6, nan_ok=True), (ra["cell"], k)
            else:
                assert va == rb[k], (ra["cell"], k)


def _mtimes(root: Path) -> dict[Path, int]:
    return {p: p.stat().st_mtime_ns for p in root.rglob("*") if p.is_file()}


# ----------------------------------------------------------------------------- no cluster needed
def test_backend_flags_are_validated(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert CLI_BACKENDS == ray_backend.BACKENDS
    out = tmp_path / "r"
    assert main(["reproduce", "--out", str(out), "--workers", "2", "--backend", "ray"]) == 2
    assert "--workers 2: with --backend ray, Ray's CPUs decide" in capsys.readouterr().err
    assert main(["reproduce", "--out", str(out), "--ray-address", "head:6379"]) == 2
    assert "--ray-address: only meaningful with --backend ray" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["sweep", "nosuch.toml", "--out", str(out), "--backend", "spark"])
    assert "invalid choice: 'spark'" in capsys.readouterr().err
    assert not out.exists()
    assert ray_backend.host_device_flags("--a=1 --xla_force_host_platform_device_count=4 --b", 1) == (
        "--a=1 --b --xla_force_host_platform_device_count=1"
    )
    assert ray_backend.host_device_flags("", 2) == "--xla_force_host_platform_device_count=2"
    opts = ray_backend.task_options(ray_backend.Task("job x", os.getenv, ("HOME",)))
    assert opts["num_cpus"] == 1 and opts["name"] == "job x" and not opts["retry_exceptions"]
    assert opts["runtime_env"]["env_vars"]["XLA_FLAGS"].endswith("--xla_force_host_platform_device_count=1")


def test_an_unreachable_cluster_is_refused_at_once(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("ray")
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    out = tmp_path / "r"
    t0 = time.monotonic()
    assert main(["reproduce", "--out", str(out), "--backend", "ray", "--ray-address", f"127.0.0.1:{port}"]) == 2
    assert f"127.0.0.1:{port}: no Ray cluster answers there" in capsys.readouterr().err
    monkeypatch.setenv("RAY_ADDRESS", "no-port")
    assert main(["reproduce", "--out", str(out), "--backend", "ray"]) == 2
    assert "'no-port': expected HOST:PORT" in capsys.readouterr().err
    assert time.monotonic() - t0 < 15 and not out.exists()  # ray.init would have retried for minutes


def test_missing_ray_is_a_clear_config_error(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = extras.importlib.import_module

    def no_ray(name: str, *args: Any, **kwargs: Any) -> Any:
        if name.split(".")[0] == "ray":
            raise ModuleNotFoundError("No module named 'ray'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(extras.importlib, "import_module", no_ray)
    cfg = tmp_path / "s.toml"
    cfg.write_text(SWEEP)
    hint = "--backend ray needs the optional package 'ray', which is not installed"
    for argv in (["sweep", str(cfg), "--out", str(tmp_path / "s")], ["reproduce", "--out", str(tmp_path / "r")]):
        assert main([*argv, "--backend", "ray", "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert hint in err and "pip install 'jaxmec[ray]'" in err, err
    assert not (tmp_path / "s").exists() and not (tmp_path / "r").exists()  # refused before anything is written
    with pytest.raises(ConfigError, match="pip install 'jaxmec\\[ray\\]'"):
        ray_backend.run_tasks([ray_backend.Task("t", os.getenv, ("HOME",))], lambda t, r: None)


# ----------------------------------------------------------------------------- tasks
def test_tasks_get_one_device_and_a_failure_names_its_task(ray_cluster: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    # The driver asks for 4 host devices; every task still gets exactly one (and one CPU).
    monkeypatch.setenv("XLA_FLAGS", FLAGS.replace("count=1", "count=4"))
    got: dict[str, Any] = {}
    tasks = [
        ray_backend.Task("flags", os.getenv, ("XLA_FLAGS",)),
        ray_backend.Task("devices", jax.device_count, ()),
        ray_backend.Task("job bad", train_config, ({"algo": "nope"},)),
    ]
    with pytest.raises(ray_backend.TaskFailures, match=r"1 task\(s\) failed: job bad: algo: expected one of") as info:
        ray_backend.run_tasks(tasks, lambda task, res: got.__setitem__(task.name, res))
    assert got == {"flags": FLAGS, "devices": 1}  # the other tasks' results were recorded
    assert info.value.failures[0][0] == "job bad" and "Traceback" not in str(info.value)


#: How long the stand-in loops of the Ctrl-C test wait for their signal (s).
LOOP_LIMIT_S: float = 120.0
#: How long the Ctrl-C test waits for a loop to start before it sends the signal anyway (s).
START_WAIT_S: float = 30.0
#: How soon after the Ctrl-C every task must be back (s). A loop that was not stopped runs to LOOP_LIMIT_S from
#: its start, which is at least LOOP_LIMIT_S - START_WAIT_S = 90 s after the signal; a stopped one returns at once.
STOPPED_WITHIN_S: float = 60.0
LOOPS: tuple[str, ...] = ("loop0", "loop1", "loop2")


# Ray's cancellation of a queued task can race with a worker that has not begun it, so a cancelled stand-in loop
# could run to its limit after Ctrl-C (docs/scaling.md): the stop flag of `run_unless_stopped` covers that.
def test_ctrl_c_cancels_queued_tasks_and_stops_running_ones(ray_cluster: Any, tmp_path: Path) -> None:
    got: dict[str, Any] = {}

    def record(task: ray_backend.Task, res: Any) -> None:
        got[task.name] = res
        # Ctrl-C once the first task is back and a loop waits in its loop (Ray does not promise to start
        # the tasks in submission order, so any of them), or after START_WAIT_S if none has started (in the
        # full suite the cluster's CPUs may still be busy): then every loop must be cancelled in the queue.
        if task.name == "first":
            t0 = time.monotonic()
            while not any((tmp_path / n).exists() for n in LOOPS) and time.monotonic() - t0 < START_WAIT_S:
                time.sleep(0.02)
            got["signal_at"] = time.monotonic()
            signal.raise_signal(signal.SIGINT)

    tasks = [
        ray_backend.Task("first", os.getenv, ("HOME",)),
        *(ray_backend.Task(n, wait_for_signal, (LOOP_LIMIT_S, tmp_path / n)) for n in LOOPS),
    ]
    # The subject is run_tasks' reaction to KeyboardInterrupt, which is what Ctrl-C raises in a `jaxmec` process.
    # A pytest worker may run with SIGINT ignored (twice in the full suite the signal reached no handler: no
    # "interrupted" line, every loop ran to its limit), so the test installs Python's default for its
    # duration and says which one it found.
    found = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        t0 = time.monotonic()
        outcome = ray_backend.run_tasks(tasks, record)
    finally:
        signal.signal(signal.SIGINT, found)
    assert outcome.interrupted, f"no KeyboardInterrupt reached run_tasks (SIGINT handler found: {found!r})"
    # The loops would run LOOP_LIMIT_S without the signal: they were stopped. Timed from the signal, not from the
    # submission: on a loaded machine Ray may take a minute to start its workers and run the first task.
    done = time.monotonic()
    assert "signal_at" in got, got
    assert done - got.pop("signal_at") < STOPPED_WITHIN_S, f"{done - t0:.0f} s in all"
    assert outcome.interrupted and not outcome.failures
    # The running loops: Ray delivered SIGINT to StopOnSignal in the worker's main thread, the task returned.
    ran = [n for n in LOOPS if (tmp_path / n).exists()]
    assert all(got.get(n) == signal.SIGINT for n in ran), (got, ran)
    # 2 CPUs: at most two loops ran (and were stopped likewise); the others were cancelled in the queue.
    assert all(got.get(n) == signal.SIGINT or n in outcome.not_run for n in LOOPS), (got, outcome)
    assert set(LOOPS) - set(ran) <= set(outcome.not_run) and outcome.not_run, outcome


# ----------------------------------------------------------------------------- sweep
def test_sweep_on_ray_equals_local_and_resumes(ray_cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    cfg = tmp_path / "s.toml"
    cfg.write_text(SWEEP)
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert main(["sweep", str(cfg), "--out", str(local), "--no-progress"]) == 0
    assert main(["sweep", str(cfg), "--out", str(on_ray), "--no-progress", "--backend", "ray"]) == 0
    a, b = _jobs(local), _jobs(on_ray)
    assert [(c["id"], c["dir"], c["status"]) for c in b["cells"]] == [(c["id"], c["dir"], "done") for c in a["cells"]]
    assert [(g["status"], g["updates"]) for g in b["groups"]] == [("done", g["updates"]) for g in a["groups"]]
    for ca, cb in zip(a["cells"], b["cells"], strict=True):
        np.testing.assert_allclose(cb["final_train_mos"], ca["final_train_mos"], rtol=1e-5)
        for m, s in ca["eval"].items():
            np.testing.assert_allclose(
                [cb["eval"][m]["mean"], cb["eval"][m]["ci95"]], [s["mean"], s["ci95"]], rtol=1e-5, atol=1e-6, err_msg=m
            )
        _assert_same_rows(_rows(local / ca["dir"]), _rows(on_ray / cb["dir"]))
    _assert_same_results(on_ray, local)

    # --resume recomputes nothing: no task is even queued.
    before = _mtimes(on_ray / "cells")
    capsys.readouterr()
    args = ["sweep", str(cfg), "--out", str(on_ray), "--no-progress", "--resume", "--backend", "ray"]
    assert main(args) == 0
    err = capsys.readouterr().err
    assert err.count("skipped (finished") == 2 and "training" not in err and "queued on Ray" not in err, err
    assert _mtimes(on_ray / "cells") == before

    # Group g00 killed after its checkpoint 2; cell c002 (group g01) trained but not evaluated: the resume
    # continues g00 from checkpoint 2 and only evaluates c002 (g01 is not retrained; c003 is not touched).
    jobs = _jobs(on_ray)
    ref_rows = {c["id"]: _rows(on_ray / c["dir"]) for c in jobs["cells"]}
    for c in jobs["cells"][:2]:
        shutil.rmtree(on_ray / c["dir"] / "checkpoints" / "3")
        (on_ray / c["dir"] / "eval.json").unlink()
        c["status"], c["eval"] = "interrupted", None
    jobs["groups"][0]["status"] = "interrupted"
    jobs["cells"][2].update(status="trained", eval=None)
    (on_ray / jobs["cells"][2]["dir"] / "eval.json").unlink()
    (on_ray / "sweep.json").write_text(json.dumps(jobs))
    untouched = _mtimes(on_ray / jobs["cells"][3]["dir"])
    assert main(args) == 0
    err = capsys.readouterr().err
    assert "group g01: skipped" in err and "evaluated 1 cell(s)" in err and "g01: training" not in err, err
    assert "g00: resuming from checkpoint 2 of 3" in err, err
    assert [c["status"] for c in _jobs(on_ray)["cells"]] == ["done"] * 4
    for c in jobs["cells"][:2]:
        _assert_same_rows(ref_rows[c["id"]], _rows(on_ray / c["dir"]))
        assert sorted(p.name for p in (on_ray / c["dir"] / "checkpoints").iterdir() if p.name.isdigit()) == ["2", "3"]
    assert _mtimes(on_ray / jobs["cells"][3]["dir"]) == untouched
    _assert_same_results(on_ray, local)


# ----------------------------------------------------------------------------- reproduce
#: Slow: a reproduction runs on the executor a sweep runs on (jaxmec.experiment.orchestration), whose Ray path
#: the sweep tests above and tests/test_ray_node_loss.py exercise in the default suite.
@pytest.mark.slow
def test_reproduce_on_ray_equals_local_and_resumes_from_checkpoints(
    ray_cluster: Any, tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The tasks receive their Job objects (pickled), so the profile is swapped in this process only.
    monkeypatch.setitem(reproduce_run.PROFILES, "quick", TINY)
    names = [j.name for j in make_jobs(TINY)]
    assert names == ["grid10-qlearning-n1-mos-global", "grid10-static-n1-mos-global"]
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    assert main(["reproduce", "--profile", "quick", "--out", str(local), "--no-progress"]) == 0
    assert main(["reproduce", "--profile", "quick", "--out", str(on_ray), "--no-progress", "--backend", "ray"]) == 0
    saved = json.loads((on_ray / "jobs.json").read_text())
    table = saved["jobs"]
    assert {e["status"] for e in table.values()} == {"done"}
    for fields, name in ((EVAL_FIELDS, "eval.csv"), (CURVE_FIELDS, "curves.csv")):
        ra, rb = read_csv(local / name, fields), read_csv(on_ray / name, fields)
        assert len(ra) == len(rb) > 0
        for x, y in zip(ra, rb, strict=True):
            for f in fields:
                if isinstance(x[f], float):
                    np.testing.assert_allclose(y[f], x[f], rtol=1e-5, atol=1e-6, err_msg=f"{name} {f}")
                else:
                    assert y[f] == x[f], (name, f)
    assert "--backend ray`" in (on_ray / "report.md").read_text()

    # The Q-learning job killed after its first checkpoint: the rerun continues it from there (the rows up to
    # update 1 are kept as written, the rest recomputed to the same numbers); the done job is not recomputed.
    victim, done = (on_ray / "runs" / n for n in names)
    ref_rows = _rows(victim)
    ref_eval = json.loads((victim / "eval.json").read_text())["policies"]
    steps = sorted(int(p.name) for p in (victim / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [1, 2]
    shutil.rmtree(victim / "checkpoints" / "2")
    (victim / "eval.json").unlink()
    info = json.loads((victim / "run.json").read_text())
    (victim / "run.json").write_text(json.dumps({**info, "status": "interrupted", "updates_done": 1}))
    rows_1 = [r for r in ref_rows if r["update"] <= 1]  # metrics.jsonl keeps the rows past it, as after a kill
    table[names[0]].update(status="pending", eval_s=None)
    (on_ray / "jobs.json").write_text(json.dumps({**saved, "jobs": table}))
    untouched = _mtimes(done)
    capsys.readouterr()
    assert main(["reproduce", "--profile", "quick", "--out", str(on_ray), "--no-progress", "--backend", "ray"]) == 0
    err = capsys.readouterr().err
    assert (
        "grid10-qlearning-n1-mos-global: done" in err
        and "1/1 of this call" in err
        and "static" not in err.split("queued on Ray")[1]
    ), err
    rows = _rows(victim)
    assert rows[: len(rows_1)] == rows_1  # kept, not recomputed (their sps and wall times too)
    _assert_same_rows(ref_rows, rows)
    assert json.loads((victim / "run.json").read_text())["status"] == "finished"
    got_eval = json.loads((victim / "eval.json").read_text())["policies"]
    for pol, stats in ref_eval.items():
        np.testing.assert_allclose(got_eval[pol]["mean_mos"]["mean"], stats["mean_mos"]["mean"], rtol=1e-5)
    assert _mtimes(done) == untouched
    assert json.loads((on_ray / "jobs.json").read_text())["jobs"][names[0]]["status"] == "done"
