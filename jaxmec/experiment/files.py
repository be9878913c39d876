"""Durable files: every file jaxmec writes goes through :func:`atomic_write_text` (temp + fsync + rename)."""

from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError


def atomic_write_text(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` via a temporary file in the same folder + fsync + rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    with contextlib.suppress(OSError):  # make the rename durable (best effort)
        dfd = os.open(path.parent, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_json(path: Path, data: Any) -> None:
    """``data`` as indented, key-sorted JSON, atomically."""
    atomic_write_text(Path(path), json.dumps(data, indent=2, sort_keys=True) + "\n")


def read_json(path: Path, what: str = "file", fix: str | None = None) -> Any:
    """JSON of ``path``; ConfigError naming the file (``what`` says what it should be) if unreadable, ending in
    ``fix`` (what to do about a damaged file) when given."""
    p = Path(path)
    tail = f"; {fix}" if fix else ""
    try:
        return json.loads(p.read_text())
    except FileNotFoundError as exc:
        raise ConfigError(f"{p}: not found (is this a jaxmec {what}?)") from exc
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: invalid JSON: {exc}{tail}") from exc
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}{tail}") from exc
