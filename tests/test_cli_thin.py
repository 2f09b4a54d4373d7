"""The CLI stays thin: command modules import no other command module (only fab.cli.common) and no
function in them is over 80 lines. (The modules listed are those already converted; add the others.)"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

CLI = Path(__file__).resolve().parent.parent / "fab" / "cli"
THIN = ("check", "compile", "profiles", "simulator", "common")
COMMANDS = {p.stem for p in CLI.glob("*.py")} - {"__init__", "__main__", "common"}


@pytest.mark.parametrize("name", THIN)
def test_command_module_is_thin(name):
    tree = ast.parse((CLI / f"{name}.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            assert node.end_lineno - node.lineno + 1 <= 80, f"{name}.{node.name} is over 80 lines"
        if isinstance(node, ast.ImportFrom) and node.module:
            parts = node.module.split(".")
            assert not (parts[:2] == ["fab", "cli"] and len(parts) > 2 and parts[2] in COMMANDS), node.module
            if node.module == "fab.cli":
                assert not {a.name for a in node.names} & COMMANDS, f"{name} imports a command module"
