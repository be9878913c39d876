"""Locating and running the SUMO tools of the installed ``eclipse-sumo`` package.

SUMO is always taken from the ``sumo`` Python package (``sumo.SUMO_HOME``, binaries in
``<SUMO_HOME>/bin``, python tools under ``<SUMO_HOME>/tools``), never from a system path,
so that every build uses the pinned SUMO version (pyproject: ``eclipse-sumo==1.28.0``).
"""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import libsumo

from jaxmec.errors import SumoError, TraceError
from jaxmec.traces.inputs import open_input

try:
    import sumo  # the eclipse-sumo wheel: SUMO_HOME with the binaries and tools
except ImportError:  # pragma: no cover - a dependency of jaxmec
    sumo = None

#: How many characters of a failing tool's stderr go into the error message.
STDERR_TAIL_CHARS: int = 2000


def sumo_home() -> Path:
    """``SUMO_HOME`` of the installed ``eclipse-sumo`` Python package."""
    if sumo is None:  # pragma: no cover - dependency of jaxmec
        raise SumoError("the 'eclipse-sumo' Python package is not installed (pip install eclipse-sumo==1.28.0)")
    home = Path(sumo.SUMO_HOME)
    if not (home / "bin").is_dir():  # pragma: no cover
        raise SumoError(f"SUMO_HOME {home} of the 'sumo' package has no bin/ directory")
    return home


def sumo_binary(name: str) -> Path:
    """Path of a SUMO binary (``sumo``, ``netconvert``, ``netgenerate``, ``duarouter``)."""
    home = sumo_home()
    for candidate in (home / "bin" / name, home / "bin" / f"{name}.exe"):
        if candidate.is_file():
            return candidate
    raise SumoError(f"SUMO binary '{name}' not found under {home / 'bin'}")


def sumo_tool(relpath: str) -> Path:
    """Path of a SUMO python tool, e.g. ``randomTrips.py`` (relative to ``tools/``)."""
    path = sumo_home() / "tools" / relpath
    if not path.is_file():
        raise SumoError(f"SUMO tool '{relpath}' not found under {sumo_home() / 'tools'}")
    return path


def sumo_version() -> str:
    """Version string of the libsumo in use, e.g. ``'1.28.0'``."""
    return str(getattr(libsumo, "__version__", "unknown"))


def tool_env() -> dict[str, str]:
    """Environment for SUMO subprocesses: ``SUMO_HOME`` and ``PATH`` point at the package."""
    env = dict(os.environ)
    home = sumo_home()
    env["SUMO_HOME"] = str(home)
    env["PATH"] = str(home / "bin") + os.pathsep + env.get("PATH", "")
    return env


def run_tool(name: str, args: list[str], cwd: Path | None = None) -> str:
    """Run a SUMO binary or python tool and return its stdout.

    ``name`` is a binary name (``netgenerate``) or a ``.py`` tool path relative to
    ``tools/`` (``randomTrips.py``, run with ``sys.executable``). Raises
    :class:`SumoError` with the tool, the command line and the tail of stderr when
    the tool cannot be started or exits with a non-zero status.
    """
    if name.endswith(".py"):
        cmd = [sys.executable, str(sumo_tool(name)), *args]
    else:
        cmd = [str(sumo_binary(name)), *args]
    try:
        proc = subprocess.run(cmd, cwd=cwd, env=tool_env(), capture_output=True, text=True, check=False)
    except OSError as exc:
        raise SumoError(f"{name}: cannot run {' '.join(cmd)}: {exc}") from exc
    if proc.returncode != 0:
        tail = (proc.stderr or proc.stdout or "").strip()[-STDERR_TAIL_CHARS:]
        raise SumoError(
            f"{name} failed with exit status {proc.returncode}\n  command: {' '.join(cmd)}\n  stderr (tail):\n{tail}"
        )
    return proc.stdout


def sha256_file(path: Path) -> str:
    """sha256 hex digest of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def sha256_net_body(path: Path) -> str:
    """sha256 of a SUMO network file from its ``<net`` element on.

    netconvert/netgenerate write a ``generated on <date>`` comment and their
    configuration (with absolute paths) before ``<net``; skipping that header
    makes the digest of a generated network reproducible. A gzip/bzip2 file is
    hashed decompressed (the same network gives the same digest either way).
    """
    try:
        with open_input(Path(path)) as f:
            data = f.read()
    except (OSError, EOFError) as exc:  # gzip.BadGzipFile, bz2 "Invalid data stream", truncation
        raise TraceError(f"network file {path} is not readable (corrupt or truncated?): {exc}") from exc
    start = data.find(b"<net ")
    return hashlib.sha256(data[start if start >= 0 else 0 :]).hexdigest()
