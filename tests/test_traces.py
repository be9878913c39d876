"""Tests of the SUMO trace pipeline: build (libsumo), storage, validation, CLI."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from jaxmec.commands import main
from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank, default_trace_path, load, save
from jaxmec.traces import io as trace_io
from jaxmec.traces.build import BuildConfig, build, config_from_meta
from jaxmec.traces.io import available_traces, shipped_traces_dir
from jaxmec.traces.simulate import SlotAllocator
from jaxmec.traces.summary import summarize

TINY = BuildConfig(
    scenario="grid10",
    grid_size=3,
    seeds=(0, 1),
    duration_s=120.0,
    warmup_s=30.0,
    dt_s=10.0,
    insertion_period_s=3.0,
    max_slots=64,
)


@pytest.fixture(scope="module")
def tiny_work(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("tiny_work")


@pytest.fixture(scope="module")
def tiny(tiny_work: Path) -> TraceBank:
    """A 3 x 3 grid, 2 seeds, 12 frames of 10 s after a 30 s warm-up."""
    return build(TINY, progress=False, workdir=tiny_work)


@pytest.fixture(scope="module")
def tiny_file(tiny: TraceBank, tmp_path_factory: pytest.TempPathFactory) -> Path:
    return save(tiny, tmp_path_factory.mktemp("tiny") / "tiny.npz")


def _arrays(bank: TraceBank) -> dict[str, np.ndarray]:
    return {k: np.asarray(v) for k, v in bank.arrays().items()}


# ---------------------------------------------------------------- build


def test_tiny_build_shapes_and_dtypes(tiny: TraceBank) -> None:
    assert (tiny.num_seeds, tiny.num_frames, tiny.num_slots, tiny.num_blocks) == (2, 12, 64, 9)
    for name, (dtype, _) in ARRAY_SCHEMA.items():
        assert getattr(tiny, name).dtype == np.dtype(dtype), name
    assert tiny.dt_s == 10.0
    assert tiny.present.any(axis=2).all(), "every frame should hold vehicles"
    np.testing.assert_allclose(tiny.bs_position, tiny.area / 2)
    # 3 x 3 grid with 100 m spacing plus the 50 m margin on each side
    assert 295 < tiny.area[0] < 310 and 295 < tiny.area[1] < 310
    assert (tiny.speeds[~tiny.present] == 0).all() and (tiny.positions[~tiny.present] == 0).all()
    assert (tiny.speeds >= 0).all() and tiny.speeds.max() <= 16.67 * 1.3


def test_tiny_metadata(tiny: TraceBank) -> None:
    meta = tiny.meta
    assert meta["schema_version"] == SCHEMA_VERSION
    assert meta["scenario"] == "grid10" and meta["seeds"] == [0, 1]
    assert meta["sumo_version"].startswith("1.28")
    assert len(meta["network"]["net_sha256"]) == 64
    assert meta["warmup_s"] == 30.0 and meta["dt_s"] == 10.0 and meta["max_slots"] == 64
    assert meta["insertion"]["period_s"] == 3.0
    assert [h["name"] for h in meta["hotspots"]["hotspots"]] == ["west", "east", "north"]
    assert len(meta["hotspots"]["period_bounds_s"]) == 4
    assert config_from_meta(meta) == TINY


def test_builtin_scenarios_build_without_the_gridlock_measures(tiny: TraceBank) -> None:
    """--anti-gridlock auto is off for --scenario: today's SUMO and randomTrips options."""
    meta = tiny.meta
    assert meta["anti_gridlock"] == {"setting": "auto", "enabled": False, "sumo_options": [], "randomtrips_options": []}
    assert "--max-num-vehicles" not in meta["sumo_options"]
    assert not any(o.startswith("--device.rerouting") for o in meta["sumo_options"])
    assert "randomtrips_options" not in meta["insertion"] and "target_vehicles" not in meta["insertion"]
    assert meta["health"]["overflow"] == 0


def test_block_definition_matches_network(tiny: TraceBank, tiny_work: Path) -> None:
    """Block lane length = all incident (in + out) lanes; D_k * length = vehicle counts."""
    import sumolib

    net = sumolib.net.readNet(str(tiny_work / "grid.net.xml"))
    ids = tiny.meta["block_junction_ids"]
    for k, jid in enumerate(ids):
        node = net.getNode(jid)
        edges = list(node.getIncoming()) + list(node.getOutgoing())
        expected = sum(lane.getLength() for e in edges for lane in e.getLanes())
        assert tiny.block_lane_length[k] == pytest.approx(expected, rel=1e-5), jid
        x, y = node.getCoord()
        origin = tiny.meta["area_origin_net_coords_m"]
        np.testing.assert_allclose(tiny.block_centres[k], (x - origin[0], y - origin[1]), atol=1e-3)
    counts = tiny.block_density * tiny.block_lane_length
    np.testing.assert_allclose(counts, np.round(counts), atol=1e-3)
    # each vehicle on a normal lane counts in two blocks, on an internal lane in one
    n = tiny.present.sum(axis=2)
    total = np.round(counts).sum(axis=2)
    assert (total <= 2 * n).all() and (total >= n).all()


def test_determinism_same_seed_identical_other_seed_differs(tiny: TraceBank) -> None:
    again = build(replace(TINY, seeds=(1,)), progress=False)
    for name in ("positions", "present", "speeds", "vehicle_ids", "block_density"):
        np.testing.assert_array_equal(getattr(again, name)[0], getattr(tiny, name)[1], name)
    assert again.overflow[0] == tiny.overflow[1]
    assert not np.array_equal(tiny.positions[0], tiny.positions[1])


def test_slot_policy_invariants(tiny: TraceBank) -> None:
    for s in range(tiny.num_seeds):
        ids, present = tiny.vehicle_ids[s], tiny.present[s]
        slot_of: dict[int, int] = {}
        for t in range(tiny.num_frames):
            row = ids[t][present[t]]
            assert len(set(row.tolist())) == len(row), "a vehicle in two slots"
            for m in np.flatnonzero(present[t]):
                vid = int(ids[t, m])
                assert slot_of.setdefault(vid, int(m)) == m, "vehicle changed slot"
        assert tiny.overflow[s] == 0


def test_overflow_counted_when_m_tiny() -> None:
    bank = build(replace(TINY, seeds=(0,), max_slots=2), progress=False)
    n = bank.present.sum(axis=2)
    assert n.max() <= 2 and bank.overflow[0] > 0
    full = build(replace(TINY, seeds=(0,)), progress=False)
    running = full.present.sum()  # M=64 never overflows here
    assert int(n.sum()) + int(bank.overflow[0]) == int(running)


def test_slot_allocator_lowest_free_and_waiting() -> None:
    a = SlotAllocator(2)
    slots, dropped = a.update(["a", "b", "c"])
    assert slots == {"a": 0, "b": 1} and dropped == ["c"] and a.overflow == 1
    slots, dropped = a.update(["b", "c", "d"])  # a left: c (waiting) takes slot 0 first
    assert slots == {"b": 1, "c": 0} and dropped == ["d"] and a.overflow == 2
    slots, dropped = a.update(["d"])
    assert slots == {"d": 0} and dropped == []
    assert a.index_of == {"a": 0, "b": 1, "c": 2, "d": 3}


@settings(max_examples=60, deadline=None)
@given(st.lists(st.sets(st.integers(0, 12), max_size=10), min_size=1, max_size=15), st.integers(1, 6))
def test_slot_allocator_properties(frames: list[set[int]], m: int) -> None:
    a = SlotAllocator(m)
    held: dict[str, int] = {}
    total_dropped = 0
    for frame in frames:
        ids = [f"v{i}" for i in sorted(frame)]
        slots, dropped = a.update(ids)
        assert len(set(slots.values())) == len(slots) <= m
        assert set(slots) | set(dropped) == set(ids) and not set(slots) & set(dropped)
        for v, s in slots.items():
            if v in held:
                assert held[v] == s, "slot kept while present"
        if dropped:
            assert len(slots) == m, "overflow only when all slots are taken"
        held = dict(slots)
        total_dropped += len(dropped)
    assert a.overflow == total_dropped


# ---------------------------------------------------------------- storage


def test_save_load_roundtrip_and_bytes_reproducible(tiny: TraceBank, tmp_path: Path) -> None:
    p1 = save(tiny, tmp_path / "a.npz")
    p2 = save(tiny, tmp_path / "sub" / "b.npz")
    assert p1.read_bytes() == p2.read_bytes()
    back = load(p1)
    for name, arr in _arrays(tiny).items():
        assert isinstance(getattr(back, name), np.ndarray)
        np.testing.assert_array_equal(getattr(back, name), arr, name)
    assert back.meta == tiny.meta and back.dt_s == tiny.dt_s
    assert [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")] == []


def test_save_refuses_invalid_bank_and_keeps_old_file(tiny: TraceBank, tmp_path: Path) -> None:
    p = save(tiny, tmp_path / "x.npz")
    before = p.read_bytes()
    bad = replace(tiny, block_density=-np.asarray(tiny.block_density) - 1)
    with pytest.raises(TraceError, match="block_density"):
        save(bad, p)
    assert p.read_bytes() == before
    assert sorted(q.name for q in tmp_path.iterdir()) == ["x.npz"]


def _write_members(path: Path, bank: TraceBank, **changes: object) -> Path:
    """Write ``bank`` as a plain npz, with members replaced (None = dropped)."""
    members: dict[str, object] = dict(_arrays(bank))
    members["meta_json"] = np.asarray(bank.meta_json)
    members["dt_s"] = np.asarray(bank.dt_s)
    for k, v in changes.items():
        if v is None:
            members.pop(k)
        else:
            members[k] = v
    np.savez_compressed(path, **members)
    return path


def _meta_with(bank: TraceBank, **kv: object) -> np.ndarray:
    meta = bank.meta
    for k, v in kv.items():
        if v is None:
            meta.pop(k)
        else:
            meta[k] = v
    return np.asarray(json.dumps(meta))


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda b: {"positions": None}, "positions"),
        (lambda b: {"meta_json": None}, "meta_json"),
        (lambda b: {"speeds": np.asarray(b.speeds, np.float64)}, "'speeds': expected dtype"),
        (lambda b: {"present": np.asarray(b.present, np.int8)}, "'present': expected dtype bool"),
        (lambda b: {"overflow": np.zeros((3,), np.int32)}, "'overflow'"),
        (lambda b: {"block_density": np.asarray(b.block_density)[:, :, :-1]}, "'block_density'"),
        (lambda b: {"area": np.zeros((3,), np.float32)}, "'area'"),
        (lambda b: {"positions": np.asarray(b.positions)[..., 0]}, "'positions'"),
        (lambda b: {"block_centres": np.zeros((4, 2), np.float32)}, "'block_centres'"),
        (lambda b: {"meta_json": _meta_with(b, schema_version=99)}, "schema_version 99 found"),
        (lambda b: {"meta_json": _meta_with(b, schema_version=None)}, "schema_version"),
        (lambda b: {"meta_json": np.asarray("{not json")}, "'meta_json': not valid JSON"),
        (lambda b: {"meta_json": np.asarray("[1, 2]")}, "'meta_json': expected a JSON object"),
        (lambda b: {"speeds": np.where(b.present, np.nan, b.speeds).astype(np.float32)}, "'speeds': contains NaN"),
        (lambda b: {"block_density": np.full_like(b.block_density, np.inf)}, "'block_density': contains NaN or inf"),
        (
            lambda b: {"positions": (np.asarray(b.positions) + 1e4).astype(np.float32)},
            "'positions': .* outside the area",
        ),
        (
            lambda b: {"block_density": (np.asarray(b.block_density) - 1).astype(np.float32)},
            "'block_density': negative",
        ),
        (lambda b: {"vehicle_ids": np.full_like(b.vehicle_ids, 3)}, "'vehicle_ids'"),
    ],
)
def test_load_rejects_mutated_files(tiny: TraceBank, tmp_path: Path, change, needle) -> None:
    p = _write_members(tmp_path / "bad.npz", tiny, **change(tiny))
    with pytest.raises(TraceError, match=needle) as exc:
        load(p)
    assert str(p) in str(exc.value)


def test_load_rejects_missing_notzip_truncated(tiny_file: Path, tmp_path: Path) -> None:
    with pytest.raises(TraceError, match="nope.npz.*not found"):
        load(tmp_path / "nope.npz")
    junk = tmp_path / "junk.npz"
    junk.write_text("hello, not a zip")
    with pytest.raises(TraceError, match=f"{junk}.*not a readable"):
        load(junk)
    cut = tmp_path / "cut.npz"
    data = tiny_file.read_bytes()
    cut.write_bytes(data[: len(data) // 2])
    with pytest.raises(TraceError, match=f"{cut}.*not a readable"):
        load(cut)
    # a zip whose member is corrupted (CRC / stream error)
    broken = tmp_path / "broken.npz"
    with zipfile.ZipFile(tiny_file) as zin, zipfile.ZipFile(broken, "w") as zout:
        for info in zin.infolist():
            raw = zin.read(info.filename)
            if info.filename == "positions.npy":
                raw = raw[:200]
            zout.writestr(info.filename, raw)
    with pytest.raises(TraceError, match=str(broken)):
        load(broken)


def test_default_trace_path(tiny_file: Path) -> None:
    assert default_trace_path(tiny_file) == tiny_file
    assert default_trace_path("grid10") == shipped_traces_dir() / "grid10.npz"
    assert default_trace_path("grid10.npz") == shipped_traces_dir() / "grid10.npz"
    with pytest.raises(TraceError, match="grid10") as exc:
        default_trace_path("no_such_trace")
    assert "no_such_trace" in str(exc.value)
    with pytest.raises(TraceError, match="not found"):  # a name with a folder is a path, never a shipped bank
        default_trace_path(Path("some_folder") / "grid10.npz")


def test_shipped_banks_are_package_data(tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys) -> None:
    """The banks live in the package (jaxmec/traces/banks/), found from any working directory."""
    import jaxmec

    assert shipped_traces_dir() == Path(jaxmec.__file__).resolve().parent / "traces" / "banks"
    assert available_traces() == ["berlin", "grid10"]
    monkeypatch.chdir(tmp_path)
    assert default_trace_path("berlin").is_file()
    assert main(["traces", "info", "grid10"]) == 0
    assert "grid10" in capsys.readouterr().out


def test_shipped_banks_outside_a_folder(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A package that is not on disk (a zip): names still resolve, to temporary copies of the banks."""
    archive = tmp_path / "pkg.zip"
    with zipfile.ZipFile(archive, "w") as zf:
        zf.write(shipped_traces_dir() / "grid10.npz", "banks/grid10.npz")
    with zipfile.ZipFile(archive) as zf:
        monkeypatch.setattr(trace_io, "files", lambda package: zipfile.Path(zf))
        assert trace_io.available_traces() == ["grid10"]
        path = default_trace_path("grid10")
        assert isinstance(path, Path) and path.is_file() and load(path).meta["scenario"] == "grid10"
        with pytest.raises(TraceError, match="not a folder on disk"):
            shipped_traces_dir()
        with pytest.raises(TraceError, match="shipped traces .*: grid10"):
            default_trace_path("berlin")


def test_config_errors() -> None:
    with pytest.raises(ConfigError, match="exactly one"):
        BuildConfig(scenario="grid10", net="x.net.xml").validate()
    with pytest.raises(ConfigError, match="duration_s"):
        BuildConfig(duration_s=125.0).validate()
    with pytest.raises(ConfigError, match="scenario"):
        BuildConfig(scenario="sapporo").validate()


# ---------------------------------------------------------------- CLI


def test_cli_info_plot_ok(tiny_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    assert main(["traces", "info", str(tiny_file)]) == 0
    out = capsys.readouterr().out
    assert "S=2" in out and "T=12" in out and "short blocks" in out and "hotspot plan" in out
    png = tmp_path / "tiny.png"
    assert main(["traces", "plot", str(tiny_file), "-o", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    ("argv_fn", "needle"),
    [
        (lambda d: ["traces", "info", str(d / "missing.npz")], "missing.npz"),
        (lambda d: ["traces", "plot", str(d / "junk.npz"), "-o", str(d / "x.png")], "junk.npz"),
        (lambda d: ["traces", "build", "--net", str(d / "missing.net.xml"), "-o", str(d / "o.npz")], "missing.net.xml"),
        (lambda d: ["traces", "build", "--net", str(d / "junk.npz"), "-o", str(d / "o.npz")], "junk.npz"),
        (
            lambda d: ["traces", "build", "--scenario", "grid10", "--duration", "15", "-o", str(d / "o.npz")],
            "duration_s",
        ),
        (
            lambda d: ["traces", "build", "--scenario", "grid10", "--net", str(d / "junk.npz"), "-o", str(d / "o.npz")],
            "exactly one of",
        ),
        (
            lambda d: [
                "traces",
                "build",
                "--scenario",
                "grid10",
                "--seeds",
                "0",
                "--num-seeds",
                "2",
                "-o",
                str(d / "o.npz"),
            ],
            "--num-seeds",
        ),
    ],
)
def test_cli_bad_input_exit_2(argv_fn, needle: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "junk.npz").write_text("junk")
    assert main(argv_fn(tmp_path)) == 2
    err = capsys.readouterr().err
    assert err.startswith("jaxmec: error: ") and needle in err
    assert not (tmp_path / "o.npz").exists()


def test_cli_help_mentions_units(capsys: pytest.CaptureFixture) -> None:
    with pytest.raises(SystemExit):
        main(["traces", "build", "--help"])
    out = capsys.readouterr().out
    for word in ("(s)", "(m)", "--seeds", "--max-slots", "--margin", "--dt", "--warmup"):
        assert word in out


# ---------------------------------------------------------------- shipped traces


@pytest.mark.parametrize("name", ["grid10", "berlin"])
def test_shipped_traces_load(name: str) -> None:
    path = shipped_traces_dir() / f"{name}.npz"
    assert path.stat().st_size <= 3.5e6
    bank = load(name)
    assert bank.meta["scenario"] == name and bank.num_frames == 360 and bank.num_slots == 128
    assert bank.dt_s == 10.0 and bank.num_seeds >= 4
    s = summarize(bank)
    assert s["short_max"] >= 1 and s["short_share"] < 1.0, "uneven: some blocks short sometimes"


def _rebuild_seed0(name: str) -> None:
    bank = load(name)
    again = build(config_from_meta(bank.meta, seeds=(bank.meta["seeds"][0],)), progress=False)
    for field_name in ("positions", "present", "speeds", "vehicle_ids", "block_density"):
        np.testing.assert_array_equal(getattr(again, field_name)[0], getattr(bank, field_name)[0], field_name)
    for field_name in ("block_centres", "block_lane_length", "area", "bs_position", "road_segments"):
        np.testing.assert_array_equal(getattr(again, field_name), getattr(bank, field_name))
    assert again.overflow[0] == bank.overflow[0]
    assert again.meta["network"] == bank.meta["network"]


def test_rebuild_shipped_grid10_seed0() -> None:
    _rebuild_seed0("grid10")


@pytest.mark.slow
def test_rebuild_shipped_berlin_seed0() -> None:
    _rebuild_seed0("berlin")
