"""The results page and the README's results table agree with the result files (benchmarks/results_page.py)."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _load() -> ModuleType:
    spec = importlib.util.spec_from_file_location("results_page", ROOT / "benchmarks" / "results_page.py")
    assert spec and spec.loader
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # dataclasses look their module up there
    spec.loader.exec_module(mod)
    return mod


def test_published_pages_match_the_result_files() -> None:
    """docs/results.md and README.md hold what the files give (regenerate: python benchmarks/results_page.py)."""
    rp = _load()
    for path, text in rp.expected().items():
        assert path.read_text() == text, f"{path.relative_to(ROOT)} is stale: run python benchmarks/results_page.py"


@pytest.fixture
def copied(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> tuple[ModuleType, Path]:
    """The generator reading a copy of benchmarks/results/ that a test may change."""
    rp = _load()
    results = tmp_path / "results"
    shutil.copytree(rp.RESULTS, results)
    monkeypatch.setattr(rp, "RESULTS", results)
    return rp, results


def test_a_changed_figure_changes_the_page(copied: tuple[ModuleType, Path]) -> None:
    rp, results = copied
    before = rp.render_page(rp.sections())
    ev = results / "quickstart" / "eval.json"
    d = json.loads(ev.read_text())
    d["policies"]["trained"]["mean_mos"]["mean"] += 0.01
    ev.write_text(json.dumps(d))
    after = rp.render_page(rp.sections())
    assert after != before
    assert rp.pm(d["policies"]["trained"]["mean_mos"]) in after


def test_a_missing_file_is_named(copied: tuple[ModuleType, Path]) -> None:
    rp, results = copied
    (results / "throughput" / "env.json").unlink()
    with pytest.raises(rp.ResultError, match=r"throughput/env\.json: missing"):
        rp.sections()


def test_welch_column_is_computed_from_the_replicates(copied: tuple[ModuleType, Path]) -> None:
    """The N = 10 difference is recomputed from the replicates: moving one seed's value moves the interval."""
    rp, results = copied
    path = results / "fleet_size_10" / "grid10_magcdrl.eval.json"
    d = json.loads(path.read_text())
    reps = [r["mean_mos"] for r in d["policies"]["trained"]["replicates"]]
    q = json.loads((results / "fleet_size_10" / "grid10_qlearning_4x.eval.json").read_text())
    qreps = [r["mean_mos"] for r in q["policies"]["trained"]["replicates"]]
    want = rp.signed(rp.welch(reps, qreps))
    assert want in rp.fleet_size_10().tables[0]
