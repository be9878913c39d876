"""The layout's rules (docs/architecture.md), checked on the source: layers, cycles, imports, sizes."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "jaxmec"
#: The only place where imports inside functions are allowed (``jaxmec --help`` starts without JAX).
LAZY_IMPORTS_OK = ("commands",)
#: Public API of ``NamedTuple`` (underscored so as not to clash with field names).
NAMEDTUPLE_API = {"_fields", "_asdict", "_replace", "_make", "_field_defaults"}
#: Lines per function body, its docstring excluded, counted on ruff-formatted code (``ruff format --check`` runs
#: in CI); a nested function counts in its parent too.
MAX_FUNCTION_LINES = 60


def _modules() -> list[Path]:
    return sorted(PACKAGE.rglob("*.py"))


def _module_name(path: Path) -> str:
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def test_import_contracts_hold() -> None:
    """The import-linter contracts of pyproject.toml (layers, faces never imported inside, no cycles)."""
    exe = shutil.which("lint-imports") or str(Path(sys.executable).with_name("lint-imports"))
    res = subprocess.run([exe], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "3 kept, 0 broken" in res.stdout


def _function_level_imports(tree: ast.Module) -> list[int]:
    """Line numbers of import statements inside a function or class body."""
    lines = []

    def visit(node: ast.AST, nested: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inner = nested or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda)
            if isinstance(child, ast.Import | ast.ImportFrom) and nested:
                lines.append(child.lineno)
            visit(child, inner)

    visit(tree, False)
    return lines


def test_no_function_level_imports_outside_the_commands() -> None:
    offenders = []
    for path in _modules():
        rel = path.relative_to(PACKAGE)
        if rel.parts[0] in LAZY_IMPORTS_OK:
            continue
        lines = _function_level_imports(ast.parse(path.read_text()))
        offenders += [f"{path.relative_to(ROOT)}:{n}" for n in lines]
    assert not offenders, offenders


def _private_uses(path: Path) -> list[str]:
    """``from jaxmec.x import _y``, ``jaxmec.x._y`` and ``alias._y`` for an imported jaxmec module ``alias``."""
    tree = ast.parse(path.read_text())
    aliases: dict[str, str] = {}
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("jaxmec"):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    out.append(f"{path.name}:{node.lineno} imports {node.module}.{a.name}")
                aliases[a.asname or a.name] = f"{node.module}.{a.name}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("jaxmec"):
                    if any(p.startswith("_") and not p.startswith("__") for p in a.name.split(".")):
                        out.append(f"{path.name}:{node.lineno} imports {a.name}")
                    aliases[a.asname or a.name.split(".")[0]] = a.name
    for node in ast.walk(tree):
        if (
            isinstance(node, ast.Attribute)
            and isinstance(node.value, ast.Name)
            and node.value.id in aliases
            and node.attr.startswith("_")
            and not node.attr.startswith("__")
            and node.attr not in NAMEDTUPLE_API
        ):
            out.append(f"{path.name}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    return out


@pytest.mark.parametrize("where", ["jaxmec", "tests", "benchmarks"])
def test_no_module_uses_another_modules_private_names(where: str) -> None:
    paths = sorted((ROOT / where).rglob("*.py"))
    found = [u for p in paths for u in _private_uses(p)]
    assert not found, found


def _body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the function's end."""
    body = fn.body
    has_doc = isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant)
    if has_doc and isinstance(body[0].value.value, str):
        if len(body) == 1:
            return 0
        body = body[1:]
    return (fn.end_lineno or fn.lineno) - body[0].lineno + 1


def _long_functions(tree: ast.Module, limit: int) -> list[tuple[str, int]]:
    return [
        (f"{n.name}:{n.lineno}", k)
        for n in ast.walk(tree)
        if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef) and (k := _body_lines(n)) > limit
    ]


def test_function_length_counter() -> None:
    src = 'def f():\n    """Doc\n    more."""\n    a = 1\n    return a\n\n\ndef g():\n    return [\n        1,\n    ]\n'
    assert _long_functions(ast.parse(src), 2) == [("g:8", 3)]  # f's docstring is not counted
    assert _long_functions(ast.parse(src), 3) == []


def test_no_function_over_max_lines() -> None:
    long = {
        f"{p.relative_to(ROOT)}:{where}": n
        for p in _modules()
        for where, n in _long_functions(ast.parse(p.read_text()), MAX_FUNCTION_LINES)
    }
    assert not long, long


def test_layers_are_folders_and_faces_stay_thin() -> None:
    """The layers are packages; the user's paths (jaxmec/env.py, channel.py, gat.py, ppo.py) are faces."""
    for layer in ("traces", "sim", "agents", "experiment", "commands"):
        assert (PACKAGE / layer / "__init__.py").is_file(), layer
    for face in ("env", "channel", "gat", "ppo"):
        tree = ast.parse((PACKAGE / f"{face}.py").read_text())
        body = [n for n in tree.body if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))]
        assert all(isinstance(n, ast.ImportFrom | ast.Assign) for n in body), face
    names = {_module_name(p) for p in _modules()}
    assert {"jaxmec.sim.env", "jaxmec.agents.ppo", "jaxmec.agents.network", "jaxmec.sim.channel"} <= names
