"""The trace health detector: stuck vehicles, overflow and full frames on hand-made banks, a
deliberate gridlock flagged, the anti-gridlock measures keeping a jam moving, ``--strict`` refusing a bank
and keeping the old file, and the shipped banks' health.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from generated_nets import JAM, generated_nets

from jaxmec.commands import main
from jaxmec.traces import TraceBank, load
from jaxmec.traces.build import LEGACY_CONFIG, BuildConfig, build, config_from_meta
from jaxmec.traces.health import assess, longest_stops, problems


@pytest.fixture(scope="module")
def nets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The generated networks of :func:`generated_nets.generated_nets`."""
    return generated_nets(tmp_path_factory.mktemp("nets"))


# ---------------------------------------------------------------- detector


def _bank(
    vehicle_ids: np.ndarray, speeds: np.ndarray, dt: float = 10.0, m_over: int = 0, spare_slot: bool = True
) -> TraceBank:
    """A one-seed bank of ``vehicle_ids``/``speeds [T, M]`` (plus one always-empty slot)."""
    ids, speeds = np.asarray(vehicle_ids), np.asarray(speeds)
    if spare_slot:
        ids = np.concatenate([ids, np.full((len(ids), 1), -1)], axis=1)
        speeds = np.concatenate([speeds, np.zeros((len(speeds), 1))], axis=1)
    ids = np.asarray(ids, np.int32)[None]
    S, T, M = ids.shape
    present = ids >= 0
    return TraceBank(
        positions=np.zeros((S, T, M, 2), np.float32),
        present=present,
        speeds=np.where(present, np.asarray(speeds, np.float32)[None], 0).astype(np.float32),
        vehicle_ids=ids,
        block_density=np.zeros((S, T, 1), np.float32),
        block_centres=np.zeros((1, 2), np.float32),
        block_lane_length=np.ones(1, np.float32),
        overflow=np.asarray([m_over], np.int32),
        area=np.ones(2, np.float32) * 100,
        bs_position=np.ones(2, np.float32) * 50,
        road_segments=np.zeros((0, 2, 2), np.float32),
        dt_s=dt,
        meta_json=json.dumps({"schema_version": 1}),
    )


def test_stuck_detector_counts_consecutive_still_frames_per_vehicle() -> None:
    """31 still frames of 10 s = 300 s -> stuck; 30 frames (290 s) -> not; a new vehicle in
    the same slot starts a new run; a moving frame resets it."""
    T = 40
    ids = np.full((T, 3), -1)
    speeds = np.ones((T, 3))
    ids[:31, 0] = 0
    speeds[:31, 0] = 0.0  # vehicle 0 still for 31 frames
    ids[:30, 1] = 1
    speeds[:30, 1] = 0.05  # vehicle 1 still (< 0.1 m/s) for 30 frames
    ids[30:, 1] = 2
    speeds[30:, 1] = 0.0  # vehicle 2 takes slot 1: 10 still frames only
    ids[:, 2] = 3
    speeds[:, 2] = 0.0
    speeds[20, 2] = 0.5  # vehicle 3 moves once: runs of 20 and 19 frames
    seen, secs = longest_stops(ids, speeds, ids >= 0, 10.0)
    assert seen.tolist() == [0, 1, 2, 3]
    assert secs.tolist() == [300.0, 290.0, 90.0, 190.0]
    report = assess(_bank(ids, speeds))
    assert (report["stuck_vehicles"], report["vehicles"]) == (1, 4)
    assert report["stuck_share"] == 0.25 and report["longest_stop_s"] == 300.0
    assert any("25.0% of the vehicles" in p for p in problems(report))
    lenient = assess(_bank(ids, speeds), stuck_time_s=400.0)
    assert lenient["stuck_vehicles"] == 0 and problems(lenient) == []
    strict_speed = assess(_bank(ids, speeds), stuck_speed_mps=0.01, stuck_time_s=200.0)
    assert strict_speed["stuck_vehicles"] == 1, "vehicle 1 at 0.05 m/s is not still below 0.01"


def test_detector_overflow_full_frames_and_target() -> None:
    ids = np.arange(20).reshape(10, 2)
    report = assess(_bank(ids, np.ones((10, 2)), m_over=5, spare_slot=False))
    assert report["overflow"] == 5 and report["full_frame_share"] == 1.0
    assert report["in_area_mean"] == 2.5 and report["present_mean"] == 2.0
    msgs = problems(report, target_vehicles=2.0)
    assert len(msgs) == 3  # overflow, full frames, 25% off the target
    assert any("--max-slots" in m and "5 vehicle-frames" in m for m in msgs)
    assert any("+25% off the target --vehicles 2" in m for m in msgs)
    half = assess(_bank(np.where(ids < 10, ids, -1), np.ones((10, 2)), spare_slot=False))
    assert half["full_frame_share"] == 0.5
    assert len(problems(half)) == 1 and "50.0% of the frames hold all slots" in problems(half)[0]
    assert problems(assess(_bank(ids, np.ones((10, 2))))) == []  # never full, nothing lost


@pytest.fixture(scope="module")
def jammed(nets: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> TraceBank:
    """rand_small without the measures at one trip every 0.3 s: a gridlock."""
    cfg = BuildConfig(
        scenario=None, net=str(nets["rand_small"]), insertion_period_s=0.3, anti_gridlock="off", max_slots=64, **JAM
    )
    return build(cfg, progress=False)


def test_gridlocked_bank_is_flagged(jammed: TraceBank) -> None:
    report = jammed.meta["health"]
    assert report["stuck_share"] > 0.10 and report["overflow"] > 0
    msgs = problems(report, gridlock_measures=False)
    assert any("stood still" in m and "--anti-gridlock on" in m for m in msgs)
    assert any("overflowed" in m for m in msgs)


def test_measures_cap_vehicles_at_m_and_keep_traffic_moving(nets: dict[str, Path]) -> None:
    """The same demand with the measures: SUMO never has more than M vehicles (no overflow),
    nothing stands still for 5 min, and the saturation is still reported (full frames)."""
    cfg = BuildConfig(scenario=None, net=str(nets["rand_small"]), insertion_period_s=0.3, max_slots=64, **JAM)
    bank = build(cfg, progress=False)
    meta = bank.meta
    assert meta["anti_gridlock"]["enabled"]
    assert "--device.rerouting.probability" in meta["sumo_options"]
    i = meta["sumo_options"].index("--max-num-vehicles")
    assert meta["sumo_options"][i + 1] == "64"
    report = meta["health"]
    assert report["overflow"] == 0 and report["stuck_share"] < 0.02
    assert any("hold all slots" in m for m in problems(report))


def test_strict_refuses_and_keeps_the_old_file(
    nets: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    out = tmp_path / "tiny.npz"
    out.write_bytes(b"old bank")
    argv = [
        "traces",
        "build",
        "--net",
        str(nets["spider"]),
        "--period",
        "1",
        "--max-slots",
        "4",
        "--anti-gridlock",
        "off",
        "--duration",
        "200",
        "--warmup",
        "60",
        "--hotspots",
        "none",
        "--no-progress",
        "-o",
        str(out),
    ]
    assert main([*argv, "--strict"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxmec: error: --strict") and "overflowed" in err and "limit 0" in err
    assert out.read_bytes() == b"old bank"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tiny.npz"]
    fresh = tmp_path / "fresh.npz"
    assert main([*argv[:-1], str(fresh), "--strict"]) == 2 and not fresh.exists()
    capsys.readouterr()
    assert main(argv) == 0  # without --strict: written, with a warning on stderr
    captured = capsys.readouterr()
    assert "jaxmec: warning:" in captured.err and "--max-slots" in captured.err
    assert "health: WARNING" in captured.out
    assert load(out).num_slots == 4


def test_shipped_banks_are_healthy_and_old_metadata_rebuilds_the_old_way(
    capsys: pytest.CaptureFixture,
) -> None:
    for name in ("grid10", "berlin"):
        bank = load(name)
        assert "health" not in bank.meta and "anti_gridlock" not in bank.meta["config"]
        report = assess(bank)
        assert problems(report) == [] and report["teleports"] == 0
        cfg = config_from_meta(bank.meta)
        assert cfg.anti_gridlock == LEGACY_CONFIG["anti_gridlock"] == "off"
        assert not cfg.gridlock_measures and cfg.target_vehicles is None
        assert main(["traces", "info", name]) == 0
        out = capsys.readouterr().out
        assert "health: stuck" in out and "gridlock measures: off" in out and "health: ok" in out
