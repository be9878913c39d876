"""A full disk during training: one clear error, no temporary checkpoint left, ``--resume`` continues.

The end-to-end test mounts a tmpfs (root and a kernel that allows it; skipped otherwise) and fills it so that
the run's files fit but its checkpoints do not.
"""

from __future__ import annotations

import errno
import json
import os
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from tiny_cli import tiny

from jaxmec.commands import main
from jaxmec.experiment import storage
from jaxmec.experiment.rundir import checkpoint_steps

UPDATES = 8
BUDGET = UPDATES * 20  # tiny(): 4 envs x 5 slots per update


def test_storage_cause_finds_the_errno_through_wrappers() -> None:
    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device", "/x/file")
        except OSError as inner:
            raise RuntimeError("orbax: save failed") from inner
    except RuntimeError as outer:
        got = storage.storage_cause(outer)
    assert got is not None and got.errno == errno.ENOSPC
    # Only named in a message (tensorstore's errors carry no errno).
    got = storage.storage_cause(ValueError("Error writing local file: [OS error 28: No space left on device]"))
    assert got is not None and got.errno == errno.ENOSPC
    assert storage.storage_cause(ValueError("shape mismatch")) is None
    assert storage.storage_cause(OSError(errno.ENOENT, "No such file or directory")) is None


def test_run_size_estimate_counts_kept_checkpoints_and_rows() -> None:
    over = storage.CHECKPOINT_OVERHEAD_BYTES
    # keep 2 of 10 checkpoints: 2 kept + 1 being written; 100 rows.
    assert storage.estimate_run_bytes(1000, 2, 10, 100) == 3 * (1000 + over) + 100 * storage.ROW_BYTES
    # Fewer checkpoints than kept: only those (+ the one being written).
    assert storage.estimate_run_bytes(1000, 5, 1, 0) == 2 * (1000 + over)


def test_short_free_space_warns(tmp_path: Path, capsys: pytest.CaptureFixture, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(storage, "free_bytes", lambda path: 10 * 1024)
    assert storage.warn_if_short(tmp_path / "run", 3 * 1024 * 1024)
    err = capsys.readouterr().err
    assert "10.0 KiB free" in err and "3.0 MiB" in err and "--resume" in err
    assert not storage.warn_if_short(tmp_path / "run", 1024)


def _du(path: Path) -> int:
    """Bytes allocated to the files under ``path`` (whole blocks, as a tmpfs counts them)."""
    return sum(p.stat().st_blocks * 512 for p in path.rglob("*") if p.is_file())


@pytest.fixture
def small_fs(tmp_path: Path):
    """A 16 MiB tmpfs mounted at ``tmp_path / "fs"`` (skipped where mounting is not allowed)."""
    mnt = tmp_path / "fs"
    mnt.mkdir()
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=16m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], check=False)


def test_full_disk_during_a_checkpoint_stops_cleanly_and_resumes(
    tmp_path: Path, small_fs: Path, capsys: pytest.CaptureFixture
) -> None:
    # How much a checkpoint of this run takes, measured on an ordinary folder.
    ref = tmp_path / "ref"
    assert main(["train", "--out", str(ref), *tiny(BUDGET)]) == 0
    capsys.readouterr()
    steps = checkpoint_steps(ref)
    ckpt = _du(ref / "checkpoints" / str(steps[-1]))
    files = sum(p.stat().st_blocks * 512 for p in ref.iterdir() if p.is_file())
    # Leave room for the run's files and one and a half checkpoints: a later checkpoint hits the full disk.
    free = storage.free_bytes(small_fs)
    filler = small_fs / "filler"
    filler.write_bytes(b"\0" * max(free - (files + 3 * ckpt // 2 + 64 * 1024), 0))
    out = small_fs / "run"
    assert main(["train", "--out", str(out), *tiny(BUDGET)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    m = re.search(r"jaxmec: error: cannot write (\S+): (.+?) \((.+?) free there; one checkpoint of this run needs", err)
    assert m, err
    assert m.group(1).startswith(str(out)) and "--resume" in err
    assert not list((out / "checkpoints").glob("*.orbax-checkpoint-tmp*")), "an unfinished checkpoint was left"
    assert not list(out.glob(".*.tmp")), "a temporary metrics file was left"
    done = checkpoint_steps(out)
    assert done != steps  # the run stopped before its end
    filler.unlink()
    assert main(["train", "--out", str(out), *tiny(BUDGET), "--resume"]) == 0
    capsys.readouterr()
    assert json.loads((out / "run.json").read_text())["status"] == "finished"
    assert checkpoint_steps(out) == steps
    rows = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert sorted({r["update"] for r in rows}) == list(range(1, UPDATES + 1))


def test_an_unwritable_run_folder_is_one_clear_error(small_fs: Path, capsys: pytest.CaptureFixture) -> None:
    res = subprocess.run(["mount", "-o", "remount,ro", str(small_fs)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot remount the tmpfs read-only: {res.stderr.strip()}")
    out = small_fs / "run"
    assert main(["train", "--out", str(out), *tiny(BUDGET)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    assert re.search(rf"jaxmec: error: cannot write {re.escape(str(out))}\S*: Read-only file system", err), err
    assert "nothing was written" in err and "--resume" not in err
    assert not out.exists()
