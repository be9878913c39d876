"""Saving, loading and validating trace banks (``.npz``).

A bank file is a zip of ``.npy`` arrays (one per :data:`ARRAY_SCHEMA` field) plus
``meta_json`` (a 0-d unicode array holding the metadata JSON) and ``dt_s``. It is
written with fixed zip timestamps, so equal banks give byte-identical files, to a
temporary file in the target directory that is then renamed over the target, so a
failed write never leaves a half-written bank.

The shipped banks (``grid10``, ``berlin``) are package data, ``jaxmec/traces/banks/<name>.npz``,
found through :mod:`importlib.resources`, so a name resolves in any install (editable or a wheel).
"""

from __future__ import annotations

import atexit
import io
import json
import os
import tempfile
import zipfile
from contextlib import ExitStack
from importlib.resources import as_file, files
from importlib.resources.abc import Traversable
from pathlib import Path
from typing import Any

import numpy as np

from jaxmec.errors import TraceError
from jaxmec.traces.schema import ARRAY_SCHEMA, SCHEMA_VERSION, TraceBank

#: Zip member timestamp used for every array (the zip format's earliest date).
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)
#: Tolerance (m) for present vehicles' positions outside ``[0, area]``.
AREA_TOLERANCE_M: float = 1e-3
#: Folder of the shipped banks inside the ``jaxmec.traces`` package (package data: ``<name>.npz``).
SHIPPED_DIR: str = "banks"
#: Temporary copies of shipped banks made when the package is not on disk (removed at exit).
_RESOURCE_COPIES = ExitStack()
atexit.register(_RESOURCE_COPIES.close)


def _shipped() -> Traversable:
    """The shipped banks' folder as a package resource (``jaxmec/traces/banks/``)."""
    return files("jaxmec.traces") / SHIPPED_DIR


def shipped_traces_dir() -> Path:
    """The folder of the shipped trace banks: ``jaxmec/traces/banks/`` of the installed package.

    Raises TraceError when jaxmec is installed somewhere that is not a folder on disk (e.g. a zip);
    :func:`default_trace_path` still finds the banks there (as temporary copies).
    """
    d = _shipped()
    if not isinstance(d, Path):
        raise TraceError(
            f"the shipped trace banks ({d}) are not a folder on disk: jaxmec is installed as a zip or other "
            "archive; load a bank by name (jaxmec.traces.load('grid10')) or install jaxmec unpacked"
        )
    return d


def available_traces() -> list[str]:
    """Names of the shipped trace banks (the ``<name>.npz`` files of ``jaxmec/traces/banks/``)."""
    d = _shipped()
    if not d.is_dir():
        return []
    return sorted(p.name.removesuffix(".npz") for p in d.iterdir() if p.name.endswith(".npz") and p.is_file())


def default_trace_path(name: str | os.PathLike[str]) -> Path:
    """Resolve an existing file path, or a shipped trace name (``'grid10'``) to its bank in the package.

    A bare name (no folder) that is not an existing file names a shipped bank (``grid10`` or
    ``grid10.npz`` -> ``jaxmec/traces/banks/grid10.npz`` of the installed package). Raises TraceError
    listing the shipped names when neither exists.
    """
    p = Path(name)
    if p.is_file():
        return p
    if p.parent == Path("."):
        bank = _shipped() / f"{p.name.removesuffix('.npz')}.npz"
        if bank.is_file():
            if isinstance(bank, Path):
                return bank
            # Not on disk (a zip install): a temporary copy that lives as long as the process.
            return _RESOURCE_COPIES.enter_context(as_file(bank))
    names = ", ".join(available_traces()) or "(none)"
    raise TraceError(
        f"trace '{name}' not found: not an existing file and not a shipped trace name; shipped traces "
        f"(jaxmec/traces/{SHIPPED_DIR}/ of the installed package): {names}"
    )


def save(bank: TraceBank, path: str | os.PathLike[str]) -> Path:
    """Validate ``bank`` and write it to ``path`` (compressed ``.npz``) atomically."""
    path = Path(path)
    validate(bank, source=str(path))
    members: dict[str, np.ndarray] = {name: np.ascontiguousarray(np.asarray(a)) for name, a in bank.arrays().items()}
    members["dt_s"] = np.asarray(bank.dt_s, np.float64)
    members["meta_json"] = np.asarray(bank.meta_json)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f, zipfile.ZipFile(f, "w", zipfile.ZIP_DEFLATED) as zf:
            for name, arr in members.items():
                buf = io.BytesIO()
                np.lib.format.write_array(buf, arr, allow_pickle=False)
                info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                info.external_attr = 0o644 << 16
                zf.writestr(info, buf.getvalue(), compresslevel=9)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def load(path: str | os.PathLike[str]) -> TraceBank:
    """Read and validate a trace bank (NumPy arrays, ready for ``jax.device_put``).

    ``path`` is a file or a shipped trace name (see :func:`default_trace_path`).
    Raises TraceError naming the file, the field and what was expected.
    """
    p = default_trace_path(path)
    try:
        with np.load(p, allow_pickle=False) as z:
            names = set(z.files)
            missing = [n for n in (*ARRAY_SCHEMA, "meta_json") if n not in names]
            if missing:
                raise TraceError(f"{p}: not a jaxmec trace bank: missing array(s) {', '.join(missing)}")
            data = {n: z[n] for n in (*ARRAY_SCHEMA, "meta_json") if n in names}
            dt = float(z["dt_s"]) if "dt_s" in names else None
    except TraceError:
        raise
    except Exception as exc:  # noqa: BLE001 - zipfile/zlib/numpy raise many kinds on corrupt files
        raise TraceError(
            f"{p}: not a readable .npz trace bank (corrupt or truncated?): {type(exc).__name__}: {exc}"
        ) from exc
    meta_arr = data.pop("meta_json")
    if meta_arr.dtype.kind != "U" or meta_arr.shape != ():
        raise TraceError(f"{p}: field 'meta_json': expected a 0-d unicode string array")
    meta_json = str(meta_arr)
    meta = _parse_meta(meta_json, str(p))
    if dt is None:
        dt = float(meta.get("dt_s", 0.0))
    bank = TraceBank(**data, dt_s=dt, meta_json=meta_json)
    validate(bank, source=str(p))
    return bank


def _parse_meta(meta_json: str, source: str) -> dict[str, Any]:
    try:
        meta = json.loads(meta_json)
    except json.JSONDecodeError as exc:
        raise TraceError(f"{source}: field 'meta_json': not valid JSON: {exc}") from exc
    if not isinstance(meta, dict):
        raise TraceError(f"{source}: field 'meta_json': expected a JSON object")
    if "schema_version" not in meta:
        raise TraceError(
            f"{source}: field 'meta_json': no 'schema_version'; this jaxmec supports schema version {SCHEMA_VERSION}"
        )
    if meta["schema_version"] != SCHEMA_VERSION:
        raise TraceError(
            f"{source}: schema_version {meta['schema_version']!r} found, this jaxmec "
            f"supports schema version {SCHEMA_VERSION} (rebuild with 'jaxmec traces build')"
        )
    return meta


def validate(bank: TraceBank, source: str = "<trace bank>") -> None:
    """Check dtypes, shapes, consistency and values of ``bank``; raise TraceError if wrong."""
    _parse_meta(bank.meta_json, source)
    sizes: dict[str, int] = {}
    first: dict[str, str] = {}
    for name, (dtype, dims) in ARRAY_SCHEMA.items():
        arr = getattr(bank, name)
        if not isinstance(arr, np.ndarray):
            arr = np.asarray(arr)
        if arr.dtype != np.dtype(dtype):
            raise TraceError(f"{source}: field '{name}': expected dtype {dtype}, found {arr.dtype}")
        if arr.ndim != len(dims):
            raise TraceError(
                f"{source}: field '{name}': expected {len(dims)} dims {list(dims)}, found shape {arr.shape}"
            )
        for sym, n in zip(dims, arr.shape, strict=True):
            if isinstance(sym, int):
                if n != sym:
                    raise TraceError(f"{source}: field '{name}': expected shape {list(dims)}, found {arr.shape}")
            elif sizes.setdefault(sym, n) != n:
                raise TraceError(
                    f"{source}: field '{name}': size of {sym} is {n} but field "
                    f"'{first[sym]}' has {sym}={sizes[sym]} (shape {arr.shape}, expected "
                    f"{list(dims)})"
                )
            else:
                first.setdefault(sym, name)
        if arr.dtype.kind == "f" and not np.isfinite(arr).all():
            raise TraceError(f"{source}: field '{name}': contains NaN or inf")
    for sym in ("S", "T", "M", "K"):
        if sizes.get(sym, 1) < 1:
            raise TraceError(f"{source}: {sym} must be >= 1, found {sizes.get(sym)}")
    if not (bank.dt_s > 0 and np.isfinite(bank.dt_s)):
        raise TraceError(f"{source}: field 'dt_s': expected a positive number, found {bank.dt_s}")
    area = np.asarray(bank.area)
    if (area <= 0).any():
        raise TraceError(f"{source}: field 'area': expected positive sizes (m), found {area}")
    pos, present = np.asarray(bank.positions), np.asarray(bank.present)
    p = pos[present]
    outside = (p < -AREA_TOLERANCE_M) | (p > area + AREA_TOLERANCE_M)
    if outside.any():
        i = int(np.flatnonzero(outside.any(axis=1))[0])
        raise TraceError(
            f"{source}: field 'positions': {int(outside.any(axis=1).sum())} present "
            f"vehicle position(s) outside the area [0, {area[0]:g}] x [0, {area[1]:g}] m, "
            f"e.g. {p[i].tolist()}"
        )
    if (np.asarray(bank.block_density) < 0).any():
        raise TraceError(f"{source}: field 'block_density': negative densities found")
    if (np.asarray(bank.block_lane_length) <= 0).any():
        raise TraceError(f"{source}: field 'block_lane_length': expected > 0 m everywhere")
    if (np.asarray(bank.overflow) < 0).any():
        raise TraceError(f"{source}: field 'overflow': negative counts found")
    ids = np.asarray(bank.vehicle_ids)
    if ((ids >= 0) != present).any():
        raise TraceError(
            f"{source}: field 'vehicle_ids': expected >= 0 exactly where 'present' is true (-1 in empty slots)"
        )
