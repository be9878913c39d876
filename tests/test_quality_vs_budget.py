"""benchmarks/quality_vs_budget.py's bookkeeping: a point is on disk as soon as it is measured, ``--resume``
runs only the missing budgets, and a file of another curve or an unfinished one is refused by name.

Training and evaluation are replaced by fakes (each call recorded), so these tests check the script's
file handling, not learning (the curves themselves are in docs/training.md).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest
from bench_scripts import load_script


@pytest.fixture
def qvb(monkeypatch: pytest.MonkeyPatch) -> tuple[ModuleType, list[int]]:
    """The script as a module, with ``train`` / ``evaluate_run`` faked; returns it and the budgets trained."""
    mod = load_script("quality_vs_budget")
    trained: list[int] = []

    def fake_train(cfg: Any, run_dir: Path, overwrite: bool, progress: bool) -> dict[str, Any]:
        if cfg.total_steps == 666:
            raise KeyboardInterrupt  # an interrupted point
        trained.append(cfg.total_steps)
        return {"num_updates": cfg.total_steps // 100}

    def fake_eval(run_dir: Path, **kw: Any) -> dict[str, Any]:
        v = {"mean": 3.0 + len(trained) / 100, "ci95": 0.01}
        return {
            "policies": {
                k: {"mean_mos": v} for k in ("trained", "trained_sampled", "greedy", "oracle", "bs_only", "random")
            }
        }

    monkeypatch.setattr(mod, "train", fake_train)
    monkeypatch.setattr(mod, "evaluate_run", fake_eval)
    monkeypatch.setattr(sys, "argv", ["quality_vs_budget.py", "run"])
    return mod, trained


def args(out: Path, budgets: str, resume: bool = False, label: str = "x") -> argparse.Namespace:
    return argparse.Namespace(
        scenario="synthetic",
        uavs=3,
        seeds=2,
        budgets=budgets,
        episodes=2,
        label=label,
        out=str(out),
        keep=str(out.parent / "runs"),
        set=[],
        resume=resume,
    )


def test_each_point_is_written_before_the_next_and_survives_an_interruption(qvb, tmp_path: Path) -> None:
    mod, trained = qvb
    out = tmp_path / "curve.json"
    with pytest.raises(KeyboardInterrupt):
        mod.run(args(out, "200,666"))
    saved = json.loads(out.read_text())
    assert [p["env_steps_per_seed"] for p in saved["points"]] == [200]
    assert saved["complete"] is False and saved["references"] is None
    with pytest.raises(SystemExit, match="incomplete curve.*200.*--resume"):
        mod.load_results([str(out)])


def test_resume_runs_only_the_missing_budgets(qvb, tmp_path: Path) -> None:
    mod, trained = qvb
    out = tmp_path / "curve.json"
    mod.run(args(out, "200,400"))
    assert trained == [200, 400]
    first = json.loads(out.read_text())
    assert first["complete"] is True and set(first["references"]) == {"greedy", "oracle", "bs_only", "random"}
    mod.run(args(out, "200,400,800", resume=True))
    assert trained == [200, 400, 800]
    saved = json.loads(out.read_text())
    assert [p["env_steps_per_seed"] for p in saved["points"]] == [200, 400, 800]
    assert saved["points"][:2] == first["points"]  # the resumed points are kept as measured
    assert mod.load_results([str(out)])[0]["complete"] is True


def test_resume_with_nothing_missing_still_writes_the_references(qvb, tmp_path: Path) -> None:
    mod, trained = qvb
    out = tmp_path / "curve.json"
    with pytest.raises(KeyboardInterrupt):
        mod.run(args(out, "200,666"))
    mod.run(args(out, "200", resume=True))
    assert trained == [200, 200]  # the point was kept; one run trained only for the reference rows
    saved = json.loads(out.read_text())
    assert saved["complete"] is True and len(saved["points"]) == 1


def test_resume_refuses_another_curve_by_field(qvb, tmp_path: Path) -> None:
    mod, trained = qvb
    out = tmp_path / "curve.json"
    mod.run(args(out, "200"))
    with pytest.raises(SystemExit, match=r"curve\.json: cannot resume: its 'label' is 'x'.*'y'"):
        mod.run(args(out, "400", resume=True, label="y"))
    out.write_text("{not json")
    with pytest.raises(SystemExit, match="curve.json: cannot resume from it"):
        mod.run(args(out, "400", resume=True))
    assert trained == [200]
