"""Size limits of nkbench's sources (the structure issue, #25): no module over 600 lines and
no function (decorators included) over 150, so each reads as one concept."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "nkbench"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 150


def test_no_module_over_the_limit():
    long = {
        str(f.relative_to(ROOT)): n
        for f in sorted(ROOT.rglob("*.py"))
        if (n := len(f.read_text().splitlines())) > MAX_MODULE_LINES
    }
    assert not long, f"modules over {MAX_MODULE_LINES} lines (split them): {long}"


def test_no_function_over_the_limit():
    long = {}
    for f in sorted(ROOT.rglob("*.py")):
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                start = min([node.lineno, *(d.lineno for d in node.decorator_list)])
                n = node.end_lineno - start + 1
                if n > MAX_FUNCTION_LINES:
                    long[f"{f.relative_to(ROOT)}:{node.name}"] = n
    assert not long, f"functions over {MAX_FUNCTION_LINES} lines (split them): {long}"
