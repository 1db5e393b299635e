"""docs/troubleshooting.md lists every user-facing error message the code can raise."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = [*sorted(ROOT.glob("and_dataset/**/*.py")), *sorted(ROOT.glob("cli/*.py"))]


def project_errors() -> set[str]:
    """``AndError`` and every class derived from it (by name, across the sources), plus
    click's ``UsageError`` raised by the CLI."""
    bases: dict[str, set[str]] = {}
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                names = {
                    b.id if isinstance(b, ast.Name) else getattr(b, "attr", "") for b in node.bases
                }
                bases[node.name] = names
    found = {"AndError"}
    while True:
        more = {name for name, of in bases.items() if of & found} - found
        if not more:
            return found | {"UsageError"}
        found |= more


def _fragments(node: ast.expr) -> list[str]:
    """The literal pieces of a message (f-string placeholders split them)."""
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.JoinedStr):
        return [v.value for v in node.values if isinstance(v, ast.Constant)]
    if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
        return _fragments(node.left) + _fragments(node.right)
    return []


def raised_messages() -> list[tuple[str, str]]:
    """(where, longest literal piece) of every ``raise <ProjectError>("...")``."""
    errors, found = project_errors(), []
    for path in SOURCES:
        for node in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call)):
                continue
            func = node.exc.func
            name = func.id if isinstance(func, ast.Name) else getattr(func, "attr", "")
            if name not in errors or not node.exc.args:
                continue
            pieces = [p.strip(" ;:,()") for p in _fragments(node.exc.args[0])]
            longest = max(pieces, key=len, default="")
            if len(longest) >= 6:
                found.append((f"{path.relative_to(ROOT)}:{node.lineno}", longest))
    return found


def test_every_error_message_is_in_the_troubleshooting_doc():
    doc = (ROOT / "docs" / "troubleshooting.md").read_text()
    messages = raised_messages()
    assert len(messages) > 100  # the scan finds the raise sites
    missing = [f"{where}: {text!r}" for where, text in messages if text not in doc]
    assert not missing, "not in docs/troubleshooting.md:\n" + "\n".join(missing)
