"""Faults during training: SIGKILL + resume, SIGINT, a NaN loss, an out-of-memory request.

The runs are tiny (synthetic trace, 2 UAVs, 2 envs x 4 slots, a 4-unit network) and
run as real ``jaxmec train`` subprocesses sharing one persistent XLA compilation
cache, so that each process after the first compiles nothing. docs/reliability.md
describes what the user sees in each case.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import os
import random
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxmec.agents import registry
from jaxmec.agents.base import Algorithm
from jaxmec.agents.ppo import IMITATION_METRICS, METRIC_NAMES
from jaxmec.commands import main
from jaxmec.experiment.memory import MEMORY_LIMIT_ENV
from jaxmec.experiment.rundir import checkpoint_steps, csv_columns

CSV_COLUMNS = csv_columns(METRIC_NAMES + IMITATION_METRICS)  # the default PPO config imitates

UPDATES = 32
EVERY = 4  # checkpoint_every (updates)
FAULT = [
    "--scenario",
    "synthetic",
    "--uavs",
    "2",
    "--envs",
    "2",
    "--seeds",
    "2",
    "--total-steps",
    str(UPDATES * 2 * 4),  # 32 updates of 2 envs x 4 slots
    "--set",
    "ppo.num_steps=4",
    "--set",
    "ppo.num_minibatches=1",
    "--set",
    "ppo.update_epochs=1",
    "--set",
    "updates_per_chunk=2",
    "--set",
    f"checkpoint_every={EVERY}",
    "--set",
    "keep_checkpoints=3",
    "--set",
    "env.episode_slots=6",
    "--set",
    "network.embed_dim=4",
    "--set",
    "network.local_features=4",
    "--set",
    "network.global_features=4",
    "--set",
    "network.gat_head_dim=2",
    "--set",
    "network.head_hidden=[4]",
]
LEARNING_COLS = ("mean_mos", "episode_return", "policy_loss", "value_loss", "entropy", "approx_kl")
KILLS = 3
#: Seed of the kill times (override to stress-test: JAXMEC_TEST_KILL_SEED=1 pytest tests/test_faults.py).
KILL_SEED = int(os.environ.get("JAXMEC_TEST_KILL_SEED", "7"))
TIMEOUT_S = 600.0  # a hang guard, not a timing check: under pytest-xdist the 2 cores are shared


# ----------------------------------------------------------------------------- helpers
def _with_opt_level_0(flags: str) -> str:
    """``flags`` with XLA's backend optimisation at level 0, unless they already set a level (the default test
    selection's conftest adds it: appending it again would only repeat it)."""
    opt = "--xla_backend_optimization_level"
    return flags.strip() if opt in flags else f"{flags} {opt}=0".strip()


@pytest.fixture(scope="module")
def xla_env() -> dict[str, str]:
    env = dict(os.environ)  # with the session's compilation cache (tests/conftest.py)
    env.update(
        JAX_PLATFORMS="cpu",
        PYTHONUNBUFFERED="1",
        # Tiny programs: XLA's optimisation passes cost more than they save (~11 s less compile).
        XLA_FLAGS=_with_opt_level_0(os.environ.get("XLA_FLAGS", "")),
    )
    env.pop(MEMORY_LIMIT_ENV, None)
    return env


def _start(out: Path, env: dict[str, str], *extra: str, log: Path | None = None) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "jaxmec.commands", "train", "--out", str(out), *FAULT, *extra]
    err = open(log, "w") if log else subprocess.PIPE  # noqa: SIM115 - closed by the caller's wait
    return subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=err, text=True)


def _train(out: Path, env: dict[str, str], *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "jaxmec.commands", "train", "--out", str(out), *FAULT, "--no-progress", *extra]
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=TIMEOUT_S)


def _wait_for_checkpoint_after(out: Path, step: int, proc: subprocess.Popen) -> int:
    """Poll until a finished checkpoint newer than ``step`` exists; returns it."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < TIMEOUT_S:
        steps = checkpoint_steps(out)
        if steps and steps[-1] > step:
            return steps[-1]
        if proc.poll() is not None:
            raise AssertionError(f"train exited early ({proc.returncode}): {proc.stdout.read()}")
        time.sleep(0.01)
    raise AssertionError("no checkpoint appeared in time")


def _progress(log: Path) -> list[int]:
    """The update counts tqdm printed (``N/32``)."""
    return [int(m) for m in re.findall(rf"(\d+)/{UPDATES}\b", log.read_text(errors="replace"))]


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _check_files_parse(run: Path) -> None:
    """No half-written files: every JSON/CSV file parses, the CSV has the header and the rows."""
    json.loads((run / "config.json").read_text())
    if (run / "run.json").exists():
        assert json.loads((run / "run.json").read_text())["num_updates"] == UPDATES
    if (run / "metrics.jsonl").exists():
        rows = _rows(run)
        with (run / "metrics.csv").open() as f:
            table = list(csv.DictReader(f))
        assert tuple(table[0].keys() if table else CSV_COLUMNS) == CSV_COLUMNS
        # The two files are replaced one after the other (jsonl first): a kill in between
        # leaves the CSV one flush behind, never ahead; --resume rewrites both from the jsonl.
        assert len(table) <= len(rows)
        assert [(int(t["update"]), int(t["seed"])) for t in table] == [
            (r["update"], r["seed"]) for r in rows[: len(table)]
        ]


def _assert_same_metrics(a: list[dict], b: list[dict]) -> None:
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    for ra, rb in zip(a, b, strict=True):
        for col in LEARNING_COLS:
            if ra[col] is None:
                assert rb[col] is None, (ra["update"], col)
            else:
                np.testing.assert_allclose(rb[col], ra[col], rtol=1e-5, atol=1e-6, err_msg=col)


def _final_params(run: Path) -> list[np.ndarray]:
    import jax

    from jaxmec.experiment.evaluate import load_run

    exp, state = load_run(run)
    return [np.asarray(x) for x in jax.tree.leaves(exp.algo.policy_params(state))]


@pytest.fixture(scope="module")
def reference(tmp_path_factory: pytest.TempPathFactory, xla_env: dict[str, str]) -> Path:
    """The uninterrupted run (also fills the compilation cache)."""
    out = tmp_path_factory.mktemp("faults") / "reference"
    res = _train(out, xla_env)
    assert res.returncode == 0, res.stderr
    assert [(r["update"], r["seed"]) for r in _rows(out)] == [(u, s) for u in range(1, UPDATES + 1) for s in (0, 1)]
    return out


# ----------------------------------------------------------------------------- SIGINT
@pytest.fixture(scope="module")
def sigint_run(tmp_path_factory: pytest.TempPathFactory, xla_env: dict[str, str], reference: Path) -> dict:
    """A run stopped by SIGINT after its first checkpoint; what it left, recorded at once.

    The SIGKILL test then continues this run directory (``--resume``).
    """
    base = tmp_path_factory.mktemp("sigint")
    out, log = base / "run", base / "sigint.log"
    proc = _start(out, xla_env, log=log)
    try:
        _wait_for_checkpoint_after(out, 0, proc)
        time.sleep(0.2)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=TIMEOUT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return {
        "out": out,
        "rc": proc.returncode,
        "stderr": log.read_text(),
        "steps": checkpoint_steps(out),
        "info": json.loads((out / "run.json").read_text()),
        "rows": _rows(out),
    }


def test_sigint_stops_with_checkpoint_and_message(sigint_run: dict, reference: Path) -> None:
    err = sigint_run["stderr"]
    assert sigint_run["rc"] == 130, err
    m = re.search(
        rf"jaxmec: interrupted by SIGINT at update (\d+) of {UPDATES}; checkpoint written; "
        rf"continue with: jaxmec train --out \S+ --resume",
        err,
    )
    assert m, err
    stopped = int(m.group(1))
    assert "Traceback" not in err and "SIGINT received: stopping after the current chunk" in err
    assert sigint_run["steps"][-1] == stopped < UPDATES
    assert sigint_run["info"]["status"] == "interrupted" and sigint_run["info"]["updates_done"] == stopped
    assert len(sigint_run["rows"]) == 2 * stopped
    _assert_same_metrics(_rows(reference)[: 2 * stopped], sigint_run["rows"])


# ----------------------------------------------------------------------------- SIGKILL
def test_sigint_then_sigkills_resume_equals_uninterrupted(
    sigint_run: dict, reference: Path, xla_env: dict[str, str], tmp_path: Path
) -> None:
    """Continue the SIGINT-stopped run; SIGKILL it at seeded random points, resume each time.

    Every attempt resumes (the first one the SIGINT checkpoint, so the interrupted run
    continues). Checks after every kill: the files parse, at most one checkpoint
    interval of completed updates is lost, the next resume restores the latest
    checkpoint (no fallback). Before the last resume a broken checkpoint and an
    unfinished orbax temporary directory are planted: the resume must skip both.
    The final metrics and parameters equal the uninterrupted run's.
    """
    rng = random.Random(KILL_SEED)
    out = sigint_run["out"]
    resumed_from = sigint_run["steps"][-1]
    matched = 0
    for attempt in range(KILLS):
        log = tmp_path / f"attempt{attempt}.log"
        proc = _start(out, xla_env, "--resume", log=log)
        try:
            _wait_for_checkpoint_after(out, resumed_from, proc)
            time.sleep(rng.uniform(0.0, 0.4))
            assert proc.poll() is None, "the run finished before it could be killed; make it longer"
            proc.send_signal(signal.SIGKILL)
        finally:
            proc.wait(timeout=TIMEOUT_S)
        assert proc.returncode == -signal.SIGKILL
        progress = _progress(log)
        assert progress[0] == resumed_from, "the resume did not start at the latest checkpoint"
        err = log.read_text()
        assert "warning" not in err and "Traceback" not in err, err
        matched += 1
        _check_files_parse(out)
        latest = checkpoint_steps(out)[-1]
        done = max(progress)  # completed updates tqdm had shown (a lower bound)
        assert done - latest <= EVERY, (done, latest)
        assert latest > resumed_from
        resumed_from = latest

    # A broken newer checkpoint and an unfinished orbax save must not stop the resume.
    bogus = out / "checkpoints" / str(resumed_from + EVERY)
    bogus.mkdir()
    (bogus / "_CHECKPOINT_METADATA").write_text("{not json")
    tmpdir = out / "checkpoints" / f"{resumed_from + 2 * EVERY}.orbax-checkpoint-tmp-1234567890"
    tmpdir.mkdir()
    (tmpdir / "junk").write_text("half written")
    res = _train(out, xla_env, "--resume")
    assert res.returncode == 0, res.stderr
    assert "Traceback" not in res.stderr
    assert "moved it to" in res.stderr and f"resuming from checkpoint {resumed_from}" in res.stderr
    assert sorted(p.name.split("-")[0] for p in (out / "checkpoints.corrupt").iterdir()) == [bogus.name]
    assert not tmpdir.exists()
    matched += 1
    _check_files_parse(out)
    rows = _rows(out)
    assert len({(r["update"], r["seed"]) for r in rows}) == len(rows), "duplicate metrics rows"
    _assert_same_metrics(_rows(reference), rows)
    for a, b in zip(_final_params(reference), _final_params(out), strict=True):
        np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-6)
    assert json.loads((out / "run.json").read_text())["status"] == "finished"
    assert matched == KILLS + 1  # every resume (after the SIGINT and kills 1, 2, 3) matched


# ----------------------------------------------------------------------------- NaN
def _poisoned(spec: registry.AlgorithmSpec, at: int) -> registry.AlgorithmSpec:
    """``spec`` whose chunks set the policy parameters to NaN just before update ``at`` (1-based) runs."""

    def build(*args: Any) -> Algorithm:
        algo = spec.build(*args)

        def make_chunk(k: int) -> Any:
            inner = algo.make_chunk(k)

            def chunk(state: Any, env_params: Any) -> Any:
                hit = (state.update < at) & (at <= state.update + k)  # update `at` is in this chunk
                nan = jax.tree.map(
                    lambda x: jnp.where(hit, jnp.nan, x) if jnp.issubdtype(x.dtype, jnp.floating) else x, state.params
                )
                return inner(state.replace(params=nan), env_params)

            return chunk

        return dataclasses.replace(algo, make_chunk=make_chunk)

    return dataclasses.replace(spec, build=build)


def test_nan_loss_stops_and_keeps_last_good_checkpoint(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "nan"
    monkeypatch.setitem(registry.REGISTRY, "magcdrl", _poisoned(registry.REGISTRY["magcdrl"], 5))
    assert main(["train", "--out", str(out), *FAULT, "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    msg = r"jaxmec: error: training diverged: non-finite .*policy_loss.* at update 5;"
    assert re.search(msg, err), err
    assert "checkpoints/4 (update 4), is kept" in err
    assert checkpoint_steps(out) == [4]
    info = json.loads((out / "run.json").read_text())
    assert info["status"] == "failed" and "update 5" in info["error"]
    assert [r["update"] for r in _rows(out)][-1] == 4  # the bad update's rows are not kept
    monkeypatch.undo()
    params = _final_params(out)  # the last good checkpoint restores, with finite parameters
    assert params and all(np.isfinite(p).all() for p in params)


# ----------------------------------------------------------------------------- memory
def test_out_of_memory_refused_before_anything_is_written(
    tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv(MEMORY_LIMIT_ENV, raising=False)
    out = tmp_path / "huge"
    args = ["train", "--out", str(out), *FAULT, "--no-progress"]
    big = list(args)
    big[big.index("--envs") + 1] = str(1 << 20)  # 1M envs x 1024 seeds
    big[big.index("--seeds") + 1] = "1024"
    assert main(big) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    m = re.search(r"needs an estimated [\d.]+ \w+ \((\d+) bytes: .*\) but the limit is [\d.]+ \w+ \((\d+) bytes", err)
    assert m, err
    assert int(m.group(1)) > int(m.group(2)) and "MemAvailable" in err
    assert not out.exists()
    # The limit can be set (flag or environment); the tiny run fits in 64 MiB but not 1 MiB.
    assert main([*args, "--memory-limit", "1M"]) == 2
    err = capsys.readouterr().err
    assert "--memory-limit" in err and "(1048576 bytes" in err
    monkeypatch.setenv(MEMORY_LIMIT_ENV, "1M")
    assert main(args) == 2
    assert f"${MEMORY_LIMIT_ENV}" in capsys.readouterr().err
    assert not out.exists()
    # An existing run directory is not touched by a refused --overwrite.
    out.mkdir()
    (out / "keep.txt").write_text("precious")
    assert main([*args, "--overwrite"]) == 2
    assert (out / "keep.txt").read_text() == "precious"


def test_memory_estimate_formula() -> None:
    """The estimate grows linearly in envs and seeds, and the tiny run is small."""
    from jaxmec.commands import build_parser
    from jaxmec.commands.train import train_overrides
    from jaxmec.experiment.config import train_config
    from jaxmec.experiment.experiment import Experiment
    from jaxmec.experiment.memory import estimate_memory

    def est(envs: int, seeds: int) -> dict[str, int]:
        a = build_parser().parse_args(["train", "--out", "x", *FAULT])
        a.envs, a.seeds = envs, seeds
        exp = Experiment.build(train_config(train_overrides(a)))
        return estimate_memory(exp.cfg, exp.env, exp.env_params, exp.algo, exp.abstract_state)

    e1, e2 = est(2, 1), est(4, 2)
    assert e1["total"] < 64 << 20
    assert e2["rollout"] == 4 * e1["rollout"] and e2["activations"] == 4 * e1["activations"]
    assert e2["gradients"] == 2 * e1["gradients"] and e2["env_params"] == e1["env_params"]
    assert e2["total"] == sum(v for k, v in e2.items() if k != "total")
