"""The sweep file: TOML -> validated cells -> groups of cells that share one compiled program.

Pure Python (no JAX): everything here is checked before anything is traced. See
:mod:`jaxmec.experiment.sweep` for the file layout and docs/sweep.md for the rules.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
import typing
from pathlib import Path
from typing import Any

from jaxmec.errors import ConfigError
from jaxmec.experiment.config import TrainConfig, config_dict, train_config
from jaxmec.validation import load_toml, merge, nest_dotted

#: Top-level tables of a sweep file.
TABLES: tuple[str, ...] = ("base", "grid", "sweep")

#: ``[sweep]`` options: name -> (default, minimum).
OPTIONS: dict[str, tuple[int, int]] = {
    "eval_episodes": (32, 1),  # episodes per training seed in the evaluation of every cell
    "eval_seed": (12345, 0),  # PRNG seed of the evaluation's episode draws (shared by every cell)
}

#: Top-level TrainConfig fields that only change *values* of the program's inputs (the PRNG
#: keys of the initial state), never its shapes: cells differing in them can share a program.
DYNAMIC_FIELDS: tuple[str, ...] = ("seed",)
#: TrainConfig dict fields whose entries live in the ``EnvParams`` pytree (dynamic).
DYNAMIC_TABLES: tuple[str, ...] = ("env_params",)


def is_dynamic_key(key: str) -> bool:
    """Whether grid key ``key`` (dotted) only changes values of the compiled program's inputs."""
    head = key.split(".", 1)[0]
    return key in DYNAMIC_FIELDS or head in DYNAMIC_TABLES


@dataclasses.dataclass(frozen=True)
class Cell:
    """One point of the grid: a full :class:`TrainConfig` and the swept values that made it."""

    index: int
    values: dict[str, Any]
    cfg: TrainConfig

    @property
    def id(self) -> str:
        return f"c{self.index:03d}"

    @property
    def dirname(self) -> str:
        """``cells/c003-uav_power_w=2.0-algo=ac``: the cell's run folder, relative to OUT."""
        parts = [self.id]
        for k, v in self.values.items():
            text = json.dumps(v) if not isinstance(v, str) else v
            parts.append(f"{k.rsplit('.', 1)[-1]}={text}")
        slug = re.sub(r"[^A-Za-z0-9._=+-]+", "_", "-".join(parts))[:100].rstrip("_-")
        return f"cells/{slug}"


@dataclasses.dataclass(frozen=True)
class Group:
    """Cells whose configs differ only in dynamic entries: one compiled program."""

    index: int
    cells: tuple[Cell, ...]

    @property
    def id(self) -> str:
        return f"g{self.index:02d}"

    def varying(self) -> list[str]:
        """Grid keys whose value differs between this group's cells."""
        keys = list(self.cells[0].values)
        return [k for k in keys if len({json.dumps(c.values[k]) for c in self.cells}) > 1]


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    """A parsed, validated sweep file."""

    path: Path
    base: dict[str, Any]
    grid: dict[str, list[Any]]
    options: dict[str, Any]
    cells: tuple[Cell, ...]
    groups: tuple[Group, ...]

    def to_json(self) -> dict[str, Any]:
        """What ``--resume`` compares with the saved ``sweep.json`` (JSON round-tripped)."""
        return json.loads(json.dumps({"base": self.base, "grid": self.grid, "sweep": self.options}))


# ----------------------------------------------------------------------------- parsing
def _flatten_grid(table: dict[str, Any], where: str, prefix: str = "") -> dict[str, Any]:
    """``{"ppo": {"lr": [..]}, "env_params.x": [..]}`` -> ``{"ppo.lr": [..], "env_params.x": [..]}``."""
    out: dict[str, Any] = {}
    for k, v in table.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            sub = _flatten_grid(v, where, key + ".")
        else:
            sub = {key: v}
        for sk, sv in sub.items():
            if sk in out:
                raise ConfigError(f"{where}: [grid] {sk}: given twice (as a dotted key and as a table)")
            out[sk] = sv
    return out


def check_grid_key(key: str, where: str) -> None:
    """ConfigError naming ``where`` and ``key`` unless ``key`` is a settable TrainConfig leaf (dotted)."""
    tp: Any = TrainConfig
    done: list[str] = []
    for part in key.split("."):
        if not (dataclasses.is_dataclass(tp) and isinstance(tp, type)):
            raise ConfigError(f"{where}: [grid] {key}: {'.'.join(done)} is not a table")
        names = {f.name for f in dataclasses.fields(tp)}
        if part not in names:
            what = f"keys of {'.'.join(done)}" if done else "top-level keys"
            raise ConfigError(f"{where}: [grid] {key}: unknown key (known {what}: {', '.join(sorted(names))})")
        tp = typing.get_type_hints(tp)[part]
        done.append(part)
    if dataclasses.is_dataclass(tp) and isinstance(tp, type):
        raise ConfigError(f"{where}: [grid] {key}: is a table; grid a key inside it ({key}.NAME)")


def _nest(key: str, value: Any) -> dict[str, Any]:
    return nest_dotted(key, value)


def static_signature(cfg: TrainConfig) -> str:
    """JSON of ``cfg`` without its dynamic entries: equal signatures = one compiled program."""
    d = config_dict(cfg)
    for f in (*DYNAMIC_FIELDS, *DYNAMIC_TABLES):
        d.pop(f, None)
    return json.dumps(d, sort_keys=True)


def group_cells(cells: typing.Sequence[Cell]) -> tuple[Group, ...]:
    """Cells with equal :func:`static_signature`, in order of first appearance."""
    by_sig: dict[str, list[Cell]] = {}
    for c in cells:
        by_sig.setdefault(static_signature(c.cfg), []).append(c)
    return tuple(Group(i, tuple(cs)) for i, cs in enumerate(by_sig.values()))


def parse_spec(data: dict[str, Any], path: str | Path) -> SweepSpec:
    """Validate a sweep file's dict (see :mod:`jaxmec.experiment.sweep`); errors name the file and key."""
    where = str(path)
    unknown = sorted(set(data) - set(TABLES))
    if unknown:
        raise ConfigError(f"{where}: {unknown[0]}: unknown table (expected [base], [grid] and optionally [sweep])")
    for t in TABLES:
        if t in data and not isinstance(data[t], dict):
            raise ConfigError(f"{where}: {t}: expected a table [{t}], got {data[t]!r}")
    base = dict(data.get("base", {}))
    if "grid" not in data or not data["grid"]:
        raise ConfigError(f"{where}: [grid]: missing or empty (give at least one key = [values])")
    try:
        train_config(base)
    except ConfigError as exc:
        raise ConfigError(f"{where}: [base] {exc}") from exc
    options = {k: d for k, (d, _) in OPTIONS.items()}
    for k, v in data.get("sweep", {}).items():
        if k not in OPTIONS:
            raise ConfigError(f"{where}: [sweep] {k}: unknown key (known keys: {', '.join(OPTIONS)})")
        lo = OPTIONS[k][1]
        if isinstance(v, bool) or not isinstance(v, int) or v < lo:
            raise ConfigError(f"{where}: [sweep] {k}: expected an integer >= {lo}, got {v!r}")
        options[k] = v

    grid = _flatten_grid(data["grid"], where)
    for key, values in grid.items():
        check_grid_key(key, where)
        if not isinstance(values, list):
            raise ConfigError(
                f"{where}: [grid] {key}: expected a list of values, got {values!r} ({type(values).__name__}); "
                f"write {key} = [{json.dumps(values)}] for a single value"
            )
        if not values:
            raise ConfigError(f"{where}: [grid] {key}: empty list (give at least one value)")
        seen: set[str] = set()
        for i, v in enumerate(values):
            tag = json.dumps(v, sort_keys=True)
            if tag in seen:
                raise ConfigError(f"{where}: [grid] {key}[{i}]: {v!r} is listed twice")
            seen.add(tag)
            try:
                train_config(merge(base, _nest(key, v)))
            except ConfigError as exc:
                raise ConfigError(f"{where}: [grid] {key}[{i}] = {v!r}: {exc}") from exc

    cells = []
    keys = list(grid)
    for i, combo in enumerate(itertools.product(*(grid[k] for k in keys))):
        values = dict(zip(keys, combo, strict=True))
        data_i = base
        for k, v in values.items():
            data_i = merge(data_i, _nest(k, v))
        try:
            cfg = train_config(data_i)
        except ConfigError as exc:
            desc = ", ".join(f"{k}={v!r}" for k, v in values.items())
            raise ConfigError(f"{where}: cell c{i:03d} ({desc}): {exc}") from exc
        cells.append(Cell(i, values, cfg))
    return SweepSpec(Path(path), base, grid, options, tuple(cells), group_cells(cells))


def load_spec(path: str | Path) -> SweepSpec:
    """Read and validate a sweep TOML file."""
    return parse_spec(load_toml(path), path)


def warnings(spec: SweepSpec) -> list[str]:
    """Notes about grid entries that probably do not do what was meant."""
    out = []
    al = ("env_params.los_preset", "env_params.ah_a", "env_params.ah_b")
    for key in spec.grid:
        if key not in al:
            continue
        models = sorted({c.cfg.env.los_model for c in spec.cells} - {"al-hourani"})
        if "liu" in models:
            out.append(
                f"{spec.path}: [grid] {key}: cells with env.los_model = 'liu' use only the preset's excess "
                f"losses (mu_los/mu_nlos), not its Al-Hourani S-curve; set [base.env] los_model = 'al-hourani'"
            )
        if any(m.startswith("3gpp-") for m in models):
            out.append(
                f"{spec.path}: [grid] {key}: cells with a 3GPP TR 36.777 los_model ignore the Al-Hourani preset "
                f"and S-curve entirely; set [base.env] los_model = 'al-hourani' to sweep them"
            )
    return out


def format_plan(spec: SweepSpec) -> str:
    """The cells and groups, as ``--dry-run`` prints them."""
    n_prog = len(spec.groups)
    lines = [
        f"{spec.path}: {len(spec.cells)} cell(s) in {n_prog} group(s) = {n_prog} compiled training program(s); "
        f"seeds per cell: {sorted({c.cfg.num_seeds for c in spec.cells})}"
    ]
    for g in spec.groups:
        c0 = g.cells[0]
        shared = ", ".join(f"{k}={json.dumps(v)}" for k, v in c0.values.items() if k not in g.varying())
        vary = ", ".join(g.varying()) or "-"
        lines.append(
            f"group {g.id}: {len(g.cells)} cell(s), one program; varied inside: {vary}"
            + (f"; fixed: {shared}" if shared else "")
        )
        for c in g.cells:
            vals = ", ".join(f"{k}={json.dumps(v)}" for k, v in c.values.items())
            lines.append(f"  {c.id}  {vals}  -> {c.dirname}  ({c.cfg.total_steps} slots x {c.cfg.num_seeds} seeds)")
    return "\n".join(lines)
