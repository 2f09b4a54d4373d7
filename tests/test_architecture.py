"""The layering rules of docs/architecture.md, read from the tree by ``ast``: the CLI is thin (no
function over 80 lines, no command module imports another), nothing outside fab/printers/ asks which
printer it has, nothing outside the dialect module branches on a dialect's name, design/ never
imports fab/, no module is over 800 lines, and no test imports the CLI to drive a job."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / "fab" / "cli"
COMMANDS = {p.stem for p in CLI.glob("*.py")} - {"__init__", "__main__", "common"}
SOURCES = sorted(p for d in ("fab", "design", "tools") for p in (ROOT / d).rglob("*.py"))
PRINTER_CLASSES = {"Printer", "SimulatedPrinter", "GcodeSerialPrinter", "AerotechPrinter"}


def _tree(path: Path) -> ast.Module:
    return ast.parse(path.read_text(encoding="utf-8"), filename=str(path))


def _rel(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


@pytest.mark.parametrize("path", sorted(CLI.glob("*.py")), ids=lambda p: p.stem)
def test_cli_module_is_thin(path):
    for node in ast.walk(_tree(path)):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.end_lineno - node.lineno + 1 <= 80, f"{_rel(path)}: {node.name} is over 80 lines"
        if path.stem in ("__init__", "__main__"):
            continue  # the package registers the command modules
        if isinstance(node, ast.ImportFrom) and node.module:
            parts = node.module.split(".")
            assert not (parts[:2] == ["fab", "cli"] and len(parts) > 2 and parts[2] in COMMANDS), (
                f"{_rel(path)} imports {node.module}"
            )
            if node.module == "fab.cli":
                assert not {a.name for a in node.names} & COMMANDS, f"{_rel(path)} imports a command module"


def test_no_module_over_800_lines():
    long = [(_rel(p), n) for p in SOURCES if (n := len(p.read_text(encoding="utf-8").splitlines())) > 800]
    assert long == []


def _printer_questions(tree: ast.Module) -> list[str]:
    """isinstance(x, <printer class>), type(x).__name__ and hasattr(printer, ...) in a module."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id == "isinstance" and len(node.args) == 2:
                classes = node.args[1].elts if isinstance(node.args[1], ast.Tuple) else [node.args[1]]
                names = {c.id if isinstance(c, ast.Name) else getattr(c, "attr", "") for c in classes}
                if names & PRINTER_CLASSES:
                    out.append(f"line {node.lineno}: isinstance on a printer class")
            if node.func.id == "hasattr" and node.args and "printer" in ast.unparse(node.args[0]):
                out.append(f"line {node.lineno}: hasattr({ast.unparse(node.args[0])}, ...)")
        if (
            isinstance(node, ast.Attribute)
            and node.attr == "__name__"
            and "printer" in ast.unparse(node.value)
        ):
            out.append(f"line {node.lineno}: {ast.unparse(node)}")
    return out


@pytest.mark.slow
def test_nothing_outside_the_printers_asks_which_printer_it_has():
    found = {
        _rel(p): q
        for p in SOURCES
        if not _rel(p).startswith("fab/printers/") and (q := _printer_questions(_tree(p)))
    }
    assert found == {}


@pytest.mark.slow
def test_no_branch_on_a_dialect_name_outside_the_dialect_module():
    found = []
    for p in SOURCES:
        if _rel(p) == "fab/emit/dialect.py":
            continue
        for node in ast.walk(_tree(p)):
            if isinstance(node, ast.Compare) and any(isinstance(o, (ast.Eq, ast.NotEq, ast.In)) for o in node.ops):
                sides = [node.left, *node.comparators]
                named = any(isinstance(s, ast.Constant) and s.value in ("gcode", "aerobasic") for s in sides)
                if named and any("dialect" in ast.unparse(s) or "spec" in ast.unparse(s) for s in sides):
                    found.append(f"{_rel(p)}:{node.lineno}: {ast.unparse(node)}")
    assert found == []


def test_design_never_imports_fab():
    found = []
    for p in sorted((ROOT / "design").rglob("*.py")):
        for node in ast.walk(_tree(p)):
            mods = [a.name for a in node.names] if isinstance(node, ast.Import) else (
                [node.module or ""] if isinstance(node, ast.ImportFrom) else [])  # fmt: skip
            found += [f"{_rel(p)}:{node.lineno}: {m}" for m in mods if m == "fab" or m.startswith("fab.")]
    assert found == []


@pytest.mark.slow
def test_no_test_drives_a_job_through_the_cli_nor_skips_a_project_module():
    found = []
    for p in sorted((ROOT / "tests").glob("*.py")):
        for node in ast.walk(_tree(p)):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("fab.cli."):
                found.append(f"{_rel(p)}:{node.lineno}: from {node.module} import ...")
            if (
                isinstance(node, ast.Call)
                and ast.unparse(node.func).endswith("importorskip")
                and node.args
                and isinstance(node.args[0], ast.Constant)
                and str(node.args[0].value).split(".")[0] in ("fab", "design")
            ):
                found.append(f"{_rel(p)}:{node.lineno}: importorskip({node.args[0].value!r})")
    assert found == []
