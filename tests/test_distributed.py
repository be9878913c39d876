"""Sharded training (docs/scaling.md): 2 devices and 2 processes give the numbers of 1 device.

Every run is a real ``jaxmec train`` subprocess, because the number of host devices
(``XLA_FLAGS=--xla_force_host_platform_device_count=2``) and ``jax.distributed`` must be
set up before JAX starts. The runs are tiny (synthetic trace, 2 UAVs, 2 seeds, 4 envs x 4
slots, 2 minibatches over the env axis, 4 updates) and start together, so that the
compilations overlap:

* ``ref``: 1 device (``--devices 1``);
* ``sharded``: 2 devices, envs sharded (``--shard env``), stopped after 2 updates, then
  resumed with the seeds sharded instead (``--shard seed``: the orbax checkpoint of the
  env-sharded state is restored into the other layout);
* ``multihost``: 2 processes of 1 device each on localhost (``--coordinator``, gloo), envs
  sharded over the processes, one shared run directory.

All three must give the same ``metrics.jsonl`` to float tolerance.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from jaxmec.errors import ConfigError

TINY = [
    "--scenario",
    "synthetic",
    "--uavs",
    "2",
    "--envs",
    "4",
    "--seeds",
    "2",
    "--total-steps",
    str(4 * 4 * 4),  # 4 updates of 4 envs x 4 slots
    "--set",
    "ppo.num_steps=4",
    "--set",
    "ppo.num_minibatches=2",
    "--set",
    "ppo.update_epochs=2",
    "--set",
    "updates_per_chunk=2",
    "--set",
    "checkpoint_every=2",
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
    "--no-progress",
]
#: Every metric except the timings.
SKIP_COLS = ("sps", "wall_time_s")
TIMEOUT_S = 600.0  # a hang guard, not a timing check (pytest-xdist shares the cores)
#: 2 devices reassociate the cross-device sums (measured max abs difference ~2e-6).
ATOL = 2e-5


def _env(devices: int | None) -> dict[str, str]:
    env = dict(os.environ)
    flags = "--xla_backend_optimization_level=0"  # tiny programs: XLA's passes cost more than they save
    if devices:
        flags += f" --xla_force_host_platform_device_count={devices}"
    env.update(JAX_PLATFORMS="cpu", PYTHONUNBUFFERED="1", XLA_FLAGS=flags)
    for k in (
        "JAXMEC_COORDINATOR",
        "JAXMEC_NUM_PROCESSES",
        "JAXMEC_PROCESS_ID",
        "JAXMEC_MEMORY_LIMIT",
    ):
        env.pop(k, None)
    return env


def _start(out: Path, devices: int | None, *extra: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "jaxmec.commands", "train", "--out", str(out), *TINY, *extra]
    return subprocess.Popen(cmd, env=_env(devices), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen, what: str) -> str:
    try:
        out, err = proc.communicate(timeout=TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{what}: timed out after {TIMEOUT_S} s\n{err[-3000:]}") from None
    assert proc.returncode == 0, f"{what}: exit {proc.returncode}\n{err[-3000:]}"
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _summaries(stdout: str) -> list[dict]:
    """The JSON summaries in a train process's stdout (gloo prints ``[Gloo] ...`` lines there too)."""
    return [json.loads(line) for line in stdout.splitlines() if line.startswith("{")]


def _summary(stdout: str) -> dict:
    (summary,) = _summaries(stdout)
    return summary


def _rows(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


def _max_abs_diff(a: list[dict], b: list[dict]) -> float:
    assert [(r["update"], r["seed"]) for r in a] == [(r["update"], r["seed"]) for r in b]
    worst = 0.0
    for ra, rb in zip(a, b, strict=True):
        assert set(ra) == set(rb)
        for col, va in ra.items():
            if col in SKIP_COLS:
                continue
            vb = rb[col]
            if va is None or vb is None:
                assert va is None and vb is None, (ra["update"], col)
                continue
            np.testing.assert_allclose(vb, va, rtol=1e-5, atol=ATOL, err_msg=f"{col} at update {ra['update']}")
            worst = max(worst, abs(vb - va))
    return worst


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("distributed")
    port = _free_port()
    mh = [f"--coordinator=127.0.0.1:{port}", "--num-processes=2", "--shard=env"]
    procs = {
        "ref": _start(root / "ref", 2, "--devices", "1"),
        "sharded": _start(root / "sharded", 2, "--shard", "env", "--stop-after-updates", "2"),
        "mh0": _start(root / "multihost", None, *mh, "--process-id=0"),
        "mh1": _start(root / "multihost", None, *mh, "--process-id=1"),
    }
    outs = {}
    try:
        for name, proc in procs.items():
            outs[name] = _finish(proc, name)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    resumed = _finish(_start(root / "sharded", 2, "--resume", "--shard", "seed"), "sharded resume")
    assert _summary(resumed)["updates"] == 4
    assert _summary(outs["mh0"])["updates"] == 4
    assert not _summaries(outs["mh1"]), "process 1 must not print the summary (process 0 does)"
    return {"ref": root / "ref", "sharded": root / "sharded", "multihost": root / "multihost"}


def test_two_devices_equal_one_device_and_resume_across_layouts(runs: dict[str, Path]) -> None:
    ref = _rows(runs["ref"])
    assert len(ref) == 4 * 2
    diff = _max_abs_diff(ref, _rows(runs["sharded"]))
    print(f"2 devices (env-sharded, resumed seed-sharded) vs 1 device: max abs diff {diff:.3g}")
    info = json.loads((runs["sharded"] / "run.json").read_text())
    assert info["status"] == "finished"
    # The resume ran seed-sharded (the first leg was env-sharded, see the fixture).
    assert info["layout"] == {"devices": 2, "seed_shards": 2, "env_shards": 1, "processes": 1, "platform": "cpu"}
    assert "layout" not in json.loads((runs["ref"] / "run.json").read_text())  # 1 device: the plain path


def test_two_processes_equal_one_device(runs: dict[str, Path]) -> None:
    run = runs["multihost"]
    diff = _max_abs_diff(_rows(runs["ref"]), _rows(run))
    print(f"2 processes x 1 device (env-sharded, gloo) vs 1 device: max abs diff {diff:.3g}")
    info = json.loads((run / "run.json").read_text())
    assert info["layout"]["processes"] == 2 and info["layout"]["env_shards"] == 2
    assert info["status"] == "finished"
    steps = sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())
    assert steps == [2, 4]
    # The shared checkpoint restores in one 1-device process (e.g. for jaxmec eval).
    code = textwrap.dedent(f"""
        import jax, numpy as np
        from jaxmec.experiment.evaluate import load_run
        _, state = load_run({str(run)!r})
        assert int(np.asarray(state.update)[0]) == 4
        assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves(state.params))
    """)
    res = subprocess.run(
        [sys.executable, "-c", code], env=_env(None), capture_output=True, text=True, timeout=TIMEOUT_S
    )
    assert res.returncode == 0, res.stderr[-3000:]


LAYOUT_CHECKS = """
import json, sys
from jaxmec.experiment.devices import make_layout
from jaxmec.errors import ConfigError
out = {}
for name, args in {
    "auto_seeds": (2, 4, "auto"), "auto_envs": (3, 4, "auto"), "auto_fallback": (3, 3, "auto"),
    "env": (3, 4, "env"), "seed": (2, 3, "seed"), "none": (2, 4, "none"),
}.items():
    lay = make_layout(*args)
    out[name] = [lay.seed_shards, lay.env_shards]
lay = make_layout(3, 4, "auto", devices=2)  # an explicit device count may shard envs on CPU
out["auto_envs_explicit"] = [lay.seed_shards, lay.env_shards]
for name, args, kw in [
    ("env_odd", (2, 3, "env"), {}), ("seed_odd", (3, 4, "seed"), {}), ("too_many", (2, 4, "auto"), {"devices": 3}),
    ("explicit_odd", (3, 3, "auto"), {"devices": 2}), ("bad_mode", (2, 4, "rows"), {}),
    ("no_env_axis", (2, 4, "env"), {"env_shardable": False}),
]:
    try:
        make_layout(*args, **kw)
        out[name] = None
    except ConfigError as exc:
        out[name] = str(exc)
from jaxmec.commands import main
out["cli_rc"] = main(["train", "--out", sys.argv[1], "--scenario", "synthetic", "--uavs", "2", "--envs", "3",
                      "--seeds", "2", "--shard", "env", "--set", "ppo.num_minibatches=1",
                      "--no-progress"])
print(json.dumps(out))
"""


def test_layouts_and_errors(tmp_path: Path) -> None:
    out = tmp_path / "never"
    res = subprocess.run(
        [sys.executable, "-c", LAYOUT_CHECKS, str(out)], env=_env(2), capture_output=True, text=True, timeout=TIMEOUT_S
    )
    assert res.returncode == 0, res.stderr[-3000:]
    got = json.loads(res.stdout.strip().splitlines()[-1])
    assert got["auto_seeds"] == [2, 1]  # seeds first: no gradient traffic
    # On CPU host devices (they share the cores) auto shards seeds only: env sharding measured 0.77x.
    assert got["auto_envs"] == [1, 1] and got["auto_fallback"] == [1, 1]
    assert got["auto_envs_explicit"] == [1, 2]
    assert got["env"] == [1, 2] and got["seed"] == [2, 1] and got["none"] == [1, 1]
    assert "ppo.num_envs (3) must be divisible by the device count (2)" in got["env_odd"]
    assert "num_seeds (3) must be divisible" in got["seed_odd"]
    assert "--devices" in got["too_many"] and "--devices 2" in got["explicit_odd"]
    assert "--shard" in got["bad_mode"] and "no env-batch axis" in got["no_env_axis"]
    assert got["cli_rc"] == 2 and "must be divisible" in res.stderr
    assert not out.exists()  # refused before anything was written


def test_initialize_needs_all_three_settings(monkeypatch: pytest.MonkeyPatch) -> None:
    from jaxmec.experiment import devices as distributed

    for k in ("JAXMEC_COORDINATOR", "JAXMEC_NUM_PROCESSES", "JAXMEC_PROCESS_ID"):
        monkeypatch.delenv(k, raising=False)
    assert distributed.initialize() is False
    with pytest.raises(ConfigError, match="--num-processes"):
        distributed.initialize("127.0.0.1:1234")
    monkeypatch.setenv("JAXMEC_NUM_PROCESSES", "two")
    with pytest.raises(ConfigError, match="JAXMEC_NUM_PROCESSES"):
        distributed.initialize()
    with pytest.raises(ConfigError, match="HOST:PORT"):
        distributed.initialize("localhost", 2, 0)
    with pytest.raises(ConfigError, match="0 <= I < P"):
        distributed.initialize("localhost:1", 2, 2)
    assert distributed.initialize("localhost:1", 1, 0) is False  # one process: nothing to join
