"""A lost node on Ray: a real 2-node local cluster, the second node's raylet and its workers SIGKILLed by pid
while its sweep group trains; Ray retries the group on the head node from its checkpoint and the sweep finishes
every cell."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from jaxmec.commands import main
from jaxmec.experiment.rundir import checkpoint_steps

#: No XLA optimisation passes (tiny programs), one host device per task.
FLAGS = "--xla_backend_optimization_level=0 --xla_force_host_platform_device_count=1"
UPDATES = 2000
#: Two groups (two algorithms: two programs), one cell each; long enough (2000 small updates, a checkpoint every
#: 250) that both are still training when the second node is killed.
SWEEP = f"""\
[base]
scenario = "synthetic"
num_seeds = 2
total_steps = {UPDATES * 10}
updates_per_chunk = 50
checkpoint_every = 250
[base.ppo]
num_envs = 2
num_steps = 5
num_minibatches = 1
update_epochs = 1
imitation_coef = 0.0
[base.env]
episode_slots = 6
num_uavs = 2
[base.network]
embed_dim = 4
local_features = 4
global_features = 4
gat_head_dim = 2
head_hidden = [4]

[grid]
algo = ["magcdrl", "ac"]

[sweep]
eval_episodes = 2
"""


@pytest.fixture
def two_nodes() -> Any:
    """A head node and a second node of one CPU each, started from this process (so they inherit its
    environment: the flags above and the session's compilation cache)."""
    ray = pytest.importorskip("ray")
    from ray.cluster_utils import Cluster

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("XLA_FLAGS", FLAGS)
        found = signal.signal(signal.SIGINT, signal.default_int_handler)  # as from a terminal (test_ray_backend)
        try:
            cluster = Cluster(
                initialize_head=True,
                head_node_args={
                    "num_cpus": 1,
                    "include_dashboard": False,
                    # A lost node is noticed within ~2 s (the default waits ~30 s of missed health checks).
                    "_system_config": {"health_check_period_ms": 500, "health_check_failure_threshold": 4},
                },
            )
            second = cluster.add_node(num_cpus=1)
            cluster.wait_for_nodes()
        finally:
            signal.signal(signal.SIGINT, found)
        try:
            yield cluster, second
        finally:
            if ray.is_initialized():
                ray.shutdown()
            try:
                cluster.shutdown()
            except Exception:  # noqa: BLE001 - the killed node's processes may be gone already
                pass


def _children(pid: int) -> list[int]:
    """The processes whose parent is ``pid`` (a raylet's workers)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.append(int(stat.parent.name))
    return out


def _kill_node(raylet_pid: int) -> None:
    """What a lost machine does to its Ray node: its raylet and the raylet's worker processes die at once
    (SIGKILL; a worker left alive would finish its task and hand the result over, and nothing would be lost)."""
    for pid in [raylet_pid, *_children(raylet_pid)]:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass


def _kill_when_both_train(out: Path, raylet_pid: int, killed: dict[str, Any], limit_s: float = 600.0) -> None:
    """Kill the second node (`_kill_node`) once each cell has a checkpoint and neither has finished (both tasks
    are running, one on each node: each node has one CPU)."""
    t0 = time.monotonic()
    while time.monotonic() - t0 < limit_s:
        cells = sorted((out / "cells").glob("*")) if (out / "cells").is_dir() else []
        if len(cells) == 2 and all(checkpoint_steps(c) for c in cells):
            if not any(max(checkpoint_steps(c)) >= UPDATES for c in cells):
                _kill_node(raylet_pid)
                killed["at"] = {c.name: max(checkpoint_steps(c)) for c in cells}
            return
        time.sleep(0.05)


def test_a_lost_node_is_retried_from_its_checkpoint(
    two_nodes: Any, tmp_path: Path, capfd: pytest.CaptureFixture
) -> None:
    cluster, second = two_nodes
    cfg = tmp_path / "s.toml"
    cfg.write_text(SWEEP)
    out = tmp_path / "sweep"
    raylet_pid = second.all_processes["raylet"][0].process.pid
    killed: dict[str, Any] = {}
    watcher = threading.Thread(target=_kill_when_both_train, args=(out, raylet_pid, killed), daemon=True)
    watcher.start()
    args = ["sweep", str(cfg), "--out", str(out), "--no-progress", "--backend", "ray"]
    code = main([*args, "--ray-address", cluster.address])
    watcher.join(timeout=5)
    err = capfd.readouterr().err
    assert killed.get("at"), "the second node was not killed while both groups trained"
    assert code == 0, err[-3000:]
    jobs = json.loads((out / "sweep.json").read_text())
    assert [c["status"] for c in jobs["cells"]] == ["done", "done"], jobs["cells"]
    assert "resuming from checkpoint" in err, err[-3000:]  # the retried group continued from its checkpoint
    assert "(raylet)" not in err and "ActorDiedError" not in err  # the workers' logs stay in Ray's files
    for c in jobs["cells"]:
        rows = [json.loads(x) for x in (out / c["dir"] / "metrics.jsonl").read_text().splitlines()]
        assert sorted((r["update"], r["seed"]) for r in rows) == [(u, s) for u in range(1, UPDATES + 1) for s in (0, 1)]
