"""The one orchestration of sweeps and reproductions: the job table's rules and the executors."""

from __future__ import annotations

import json
import operator
import os
from pathlib import Path

import pytest

from jaxmec.errors import ConfigError
from jaxmec.experiment import orchestration
from jaxmec.experiment.orchestration import (
    InlineExecutor,
    JobTable,
    PoolExecutor,
    empty_folder,
    keep_status,
    make_executor,
    open_folder,
    spec_difference,
)
from jaxmec.experiment.ray_backend import Task

SPEC = {"name": "quick", "ppo": {"lr": 0.005, "num_envs": 64}, "maps": ["grid10"]}


def test_spec_difference_names_dotted_paths() -> None:
    assert spec_difference(SPEC, json.loads(json.dumps(SPEC))) == []
    other = {**SPEC, "ppo": {"lr": 0.01, "num_envs": 64}, "maps": ["grid10", "berlin"], "extra": 1}
    assert spec_difference(SPEC, other) == ["extra", "maps", "ppo.lr"]
    assert spec_difference(1, 2) == ["the spec"]


def test_keep_status_keeps_finished_jobs_only_on_a_reload() -> None:
    assert keep_status("done", "trained") and keep_status("failed", "trained")
    assert not keep_status("pending", "trained") and not keep_status("done", "failed")


def test_table_round_trip_and_non_finite_floats(tmp_path: Path) -> None:
    JobTable.create(tmp_path / "t.json", SPEC, jobs={"a": {"status": "pending", "loss": float("nan")}})
    data = json.loads((tmp_path / "t.json").read_text())
    assert data["spec"] == SPEC and data["version"] == JobTable.VERSION and data["jobs"]["a"]["loss"] is None
    assert JobTable.load(tmp_path / "t.json", "reproduction").data["jobs"]["a"]["status"] == "pending"
    (tmp_path / "bad.json").write_text('{"jobs": {}}')
    with pytest.raises(ConfigError, match="bad.json: not a jaxmec job table"):
        JobTable.load(tmp_path / "bad.json", "reproduction")


def test_open_folder_rules(tmp_path: Path) -> None:
    out = tmp_path / "out"
    assert open_folder(out, SPEC, "t.json", "sweep folder") is None and not out.exists()  # writes nothing
    empty_folder(out)
    JobTable.create(out / "t.json", SPEC, jobs={})
    resumed = open_folder(out, SPEC, "t.json", "sweep folder")
    assert resumed is not None and resumed.spec == SPEC
    assert open_folder(out, SPEC, "t.json", "sweep folder", resume=True) is not None
    changed = {**SPEC, "ppo": {"lr": 0.01, "num_envs": 64}}
    with pytest.raises(ConfigError, match=r"another spec \(differs in ppo\.lr\)"):
        open_folder(out, changed, "t.json", "sweep folder")
    with pytest.raises(ConfigError, match="--overwrite to replace it or --resume"):
        open_folder(out, SPEC, "t.json", "sweep folder", resume=False)
    assert open_folder(out, changed, "t.json", "sweep folder", overwrite=True) is None
    assert (out / "t.json").exists()  # overwrite removes nothing until the caller empties the folder
    empty_folder(out)
    assert out.is_dir() and not any(out.iterdir())


def test_open_folder_refuses_foreign_folders(tmp_path: Path) -> None:
    other = tmp_path / "other"
    other.mkdir()
    (other / "keep.txt").write_text("precious")
    with pytest.raises(ConfigError, match="holds no reproduction .no t.json."):
        open_folder(other, SPEC, "t.json", "reproduction")
    with pytest.raises(ConfigError, match="t.json not found"):
        open_folder(other, SPEC, "t.json", "reproduction", resume=True)
    with pytest.raises(ConfigError, match="does not exist"):
        open_folder(tmp_path / "missing", SPEC, "t.json", "reproduction", resume=True)
    (tmp_path / "file").write_text("")
    with pytest.raises(ConfigError, match="not a directory"):
        open_folder(tmp_path / "file", SPEC, "t.json", "reproduction")
    assert (other / "keep.txt").read_text() == "precious"


def test_inline_executor_records_in_order_and_stops_when_told() -> None:
    tasks = [Task(f"t{i}", operator.add, (i, 10)) for i in range(4)]
    seen: list[tuple[str, int]] = []

    def record(task: Task, result: int) -> bool:
        seen.append((task.name, result))
        return result < 11  # t1 says it was stopped

    assert InlineExecutor().run(tasks, record) is True
    assert seen == [("t0", 10), ("t1", 11)]
    seen.clear()
    assert InlineExecutor().run(tasks, lambda t, r: seen.append((t.name, r)) is None) is False
    assert [r for _, r in seen] == [10, 11, 12, 13]


def xla_flags(_: int) -> str:
    """A worker's ``XLA_FLAGS`` (module level: the spawned workers import it by name)."""
    return os.environ.get("XLA_FLAGS", "")


def test_pool_executor_runs_every_task_on_one_device(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=4")
    tasks = [Task(f"t{i}", xla_flags, (i,)) for i in range(3)]
    seen: dict[str, str] = {}

    def record(task: Task, result: str) -> bool:
        seen[task.name] = result
        return True

    assert PoolExecutor(2, log=lambda s: None).run(tasks, record) is False
    assert set(seen) == {"t0", "t1", "t2"}
    assert all("--xla_force_host_platform_device_count=1" in v and "=4" not in v for v in seen.values())
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=4"  # restored


def test_make_executor_picks_by_flags() -> None:
    assert isinstance(make_executor("local", 1, None, "job"), InlineExecutor)
    assert isinstance(make_executor("local", 2, None, "job"), PoolExecutor)
    with pytest.raises(ConfigError, match="--backend"):
        make_executor("slurm", 1, None, "job")
    assert orchestration.FINISHED == ("trained", "done", "failed")
