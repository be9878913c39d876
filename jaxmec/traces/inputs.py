"""Input files of a build (``--net``, ``--osm``): plain, gzip or bzip2, told apart by magic bytes.

SUMO reads gzip-compressed XML natively (netconvert, sumo, duarouter, sumolib); Python's
ElementTree does not, and no SUMO tool reads bzip2. :func:`open_input` opens any of the three
for reading, :func:`plain_or_gzip` gives a path SUMO can read (a bzip2 file is decompressed into
the build's work directory first). The compression is detected from the first bytes, so a
gzipped file named ``.osm`` works, and the suffix only decides when the file is too short to say.
"""

from __future__ import annotations

import bz2
import gzip
import shutil
from pathlib import Path
from typing import IO

from jaxmec.errors import TraceError

#: Leading bytes of each compression format.
MAGIC: dict[str, bytes] = {"gzip": b"\x1f\x8b", "bz2": b"BZh"}
#: Suffix -> compression, used only when the magic bytes do not decide.
SUFFIXES: dict[str, str] = {".gz": "gzip", ".bz2": "bz2"}


def compression(path: Path) -> str:
    """``'gzip'``, ``'bz2'`` or ``'plain'`` for the file at ``path`` (TraceError if unreadable)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError as exc:
        raise TraceError(f"input file {path} cannot be read: {exc.strerror or exc}") from exc
    for kind, magic in MAGIC.items():
        if head.startswith(magic):
            return kind
    if len(head) < 3:
        return SUFFIXES.get(path.suffix.lower(), "plain")
    return "plain"


def open_input(path: Path) -> IO[bytes] | gzip.GzipFile:
    """Open a plain, gzip or bzip2 file for reading its decompressed bytes."""
    kind = compression(path)
    if kind == "gzip":
        return gzip.open(path, "rb")
    if kind == "bz2":
        return bz2.open(path, "rb")
    return open(path, "rb")


def plain_or_gzip(path: Path, workdir: Path) -> Path:
    """``path`` itself when SUMO can read it (plain or gzip), else a decompressed copy in ``workdir``.

    The copy is ``workdir/decompressed_<name without .bz2>`` (never a file of the user's next to
    ``path``); a corrupt bzip2 stream raises TraceError naming ``path``.
    """
    path = Path(path)
    if compression(path) != "bz2":
        return path
    name = path.name[: -len(".bz2")] if path.name.lower().endswith(".bz2") else path.name + ".xml"
    out = Path(workdir) / f"decompressed_{name}"
    try:
        with bz2.open(path, "rb") as src, open(out, "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
    except (OSError, EOFError) as exc:
        out.unlink(missing_ok=True)
        raise TraceError(f"input file {path} is not a readable bzip2 file: {exc}") from exc
    return out
