"""Map sets: a scenario of many maps, as a TOML file or as ``generated:K``.

A scenario part (``--scenario A,B,...``; :func:`jaxmec.traces.scenarios.scenario_names`) may be:

* a **map-set file** (``*.toml``), whose ``[[map]]`` tables each give ``path`` (a bank, relative to the file's
  folder) or ``name`` (a shipped bank, ``synthetic[:SEED]``), and optionally ``family``::

      [[map]]
      path = "grid-000.npz"
      family = "grid"

      [[map]]
      name = "berlin"

  ``jaxmec traces generate`` writes one (``maps.toml``) next to its banks;
* ``generated:K`` or ``generated:K:SEED`` (seed 0 by default): the first ``K`` maps of the generated set of
  that seed with every family (:mod:`jaxmec.traces.generate`), kept in the map cache
  (``$JAXMEC_MAP_CACHE``, default ``~/.cache/jaxmec/maps``) and built there on first use
  (:func:`jaxmec.traces.generate.materialise`).

:func:`expand` turns such a part into its maps' names; reading a map-set file checks every entry (unknown keys,
``path`` and ``name`` both or neither, a missing file) and raises an error naming the file and the map.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tomllib
from pathlib import Path

from jaxmec.errors import ConfigError, TraceError
from jaxmec.traces.procedural import FAMILIES

#: Raised whenever the generator draws a map differently (part of every generated map's identity).
GENERATOR_VERSION: int = 1
#: Environment variable: the folder of the generated-map cache.
MAP_CACHE_ENV: str = "JAXMEC_MAP_CACHE"
#: The file name of the map set that ``jaxmec traces generate`` writes.
MAP_SET_NAME: str = "maps.toml"
#: A scenario part naming generated maps: ``generated:K`` or ``generated:K:SEED``.
GENERATED_PREFIX: str = "generated:"


@dataclasses.dataclass(frozen=True)
class MapEntry:
    """One map of a map set: ``path`` (a bank file) or ``name`` (a shipped bank or ``synthetic[:SEED]``)."""

    path: str | None = None
    name: str | None = None
    family: str | None = None

    def source(self, folder: Path) -> str:
        """The scenario name of this map (a path resolved against the map set's ``folder``)."""
        return str((folder / self.path).resolve()) if self.path is not None else str(self.name)


def generated_file(family: str, index: int) -> str:
    """The file name of generated map ``index`` (``grid-000.npz``)."""
    return f"{family}-{index:03d}.npz"


def cache_dir() -> Path:
    """The generated-map cache: ``$JAXMEC_MAP_CACHE``, else ``$XDG_CACHE_HOME/jaxmec/maps`` (``~/.cache/...``)."""
    if os.environ.get(MAP_CACHE_ENV):
        return Path(os.environ[MAP_CACHE_ENV])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "jaxmec" / "maps"


def parse_generated(part: str) -> tuple[int, int] | None:
    """``generated:K[:SEED]`` -> ``(K, SEED)``; None for any other part; ConfigError for a malformed one."""
    if not part.startswith(GENERATED_PREFIX):
        return None
    fields = part[len(GENERATED_PREFIX) :].split(":")
    if len(fields) > 2 or not all(f.isdigit() for f in fields) or int(fields[0]) < 1:
        raise ConfigError(
            f"scenario {part!r}: expected generated:K or generated:K:SEED with integers K >= 1 and SEED >= 0"
        )
    return int(fields[0]), int(fields[1]) if len(fields) == 2 else 0


def generated_folder(seed: int) -> Path:
    """The cache folder of the generated set of ``seed``."""
    return cache_dir() / f"generated-s{seed}-v{GENERATOR_VERSION}"


def generated_paths(count: int, seed: int) -> list[str]:
    """The bank paths of ``generated:COUNT:SEED`` (every family, cycled in :data:`FAMILIES` order)."""
    folder = generated_folder(seed)
    return [str(folder / generated_file(FAMILIES[i % len(FAMILIES)], i)) for i in range(count)]


def _entry(raw: object, where: str) -> MapEntry:
    if not isinstance(raw, dict):
        raise ConfigError(f"{where}: expected a table with path or name, got {raw!r}")
    unknown = sorted(set(raw) - {"path", "name", "family"})
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; expected path or name, and family")
    if ("path" in raw) == ("name" in raw):
        raise ConfigError(f"{where}: expected exactly one of path (a bank file) or name (a shipped bank)")
    for key in ("path", "name", "family"):
        if key in raw and not (isinstance(raw[key], str) and raw[key].strip()):
            raise ConfigError(f"{where}: {key} must be a non-empty string, got {raw[key]!r}")
    return MapEntry(path=raw.get("path"), name=raw.get("name"), family=raw.get("family"))


def read_map_set(path: str | Path) -> list[MapEntry]:
    """The entries of a map-set file, each checked (its ``path`` must exist); errors name the file and the map."""
    path = Path(path)
    if not path.is_file():
        raise TraceError(f"map set {path}: the file does not exist")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"map set {path}: not a readable TOML file: {exc}") from exc
    maps = data.get("map")
    extra = sorted(set(data) - {"map"})
    if extra or not isinstance(maps, list) or not maps:
        raise ConfigError(f"map set {path}: expected one or more [[map]] tables and nothing else, got {sorted(data)}")
    entries = [_entry(raw, f"map set {path}, map {i + 1}") for i, raw in enumerate(maps)]
    for i, e in enumerate(entries):
        if e.path is not None and not (path.parent / e.path).is_file():
            raise TraceError(f"map set {path}, map {i + 1}: {path.parent / e.path} does not exist")
    return entries


def write_map_set(path: str | Path, entries: list[MapEntry], comment: str = "") -> Path:
    """Write a map-set file (TOML strings written as JSON strings, which TOML reads alike)."""
    lines = [f"# {line}" for line in comment.splitlines()]
    for e in entries:
        lines.append("\n[[map]]")
        for key in ("path", "name", "family"):
            value = getattr(e, key)
            if value is not None:
                lines.append(f"{key} = {json.dumps(value)}")
    path = Path(path)
    path.write_text("\n".join(lines).lstrip("\n") + "\n", encoding="utf-8")
    return path


def expand(part: str) -> list[str]:
    """The map names of one scenario part: a map-set file's maps, ``generated:K[:SEED]``'s cache paths, or the
    part itself."""
    generated = parse_generated(part)
    if generated is not None:
        return generated_paths(*generated)
    if part.endswith(".toml"):
        folder = Path(part).parent
        return [e.source(folder) for e in read_map_set(part)]
    return [part]
