"""The house (docs/architecture.md): packages in layers, imports only downward, no circles.

Every import counts, including those inside functions and under ``TYPE_CHECKING``: a type
two modules share lives below both.
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "and_dataset"

# Bottom to top; a package imports only packages of lower layers (those of one layer sit
# beside each other and import neither way). The order data flows through the stages.
LAYERS = [
    ["core"],
    ["geometry", "storage"],
    ["sources"],
    ["ingest", "synthetic"],
    ["blur"],
    ["clips"],
    ["shards"],
    ["loader", "interop"],
    ["lookout.model"],
    ["lookout.train", "lookout.evaluate"],
    ["lookout.deploy"],
    ["viz"],
    ["run"],
]
LAYER = {p: i for i, group in enumerate(LAYERS) for p in group}
MAX_LINES = 410  # "no module over about 400 lines"


def _modules() -> dict[str, Path]:
    out = {}
    for p in PKG.rglob("*.py"):
        rel = p.relative_to(ROOT).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _target(name: str) -> str:
    """The module an import of ``name`` loads (the longest known prefix)."""
    while name not in MODULES:
        name = name.rsplit(".", 1)[0]
    return name


def _imports(path: Path) -> set[str]:
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {_target(a.name) for a in node.names if a.name.startswith("and_dataset")}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            if node.module.startswith("and_dataset"):
                for a in node.names:  # ``from pkg import module`` imports the module
                    full = f"{node.module}.{a.name}"
                    found.add(full if full in MODULES else _target(node.module))
    return found


EDGES = {m: _imports(p) - {m} for m, p in MODULES.items()}


def _package(module: str) -> str | None:
    parts = module.split(".")[1:]
    if not parts:
        return None  # the root: read_ingested and __version__ only
    if parts[0] == "lookout" and len(parts) > 1:
        return f"lookout.{parts[1]}"
    return parts[0]


def test_every_package_has_a_layer():
    packages = {_package(m) for m in MODULES} - {None, "lookout"}
    assert packages == set(LAYER), "add new packages to LAYERS (and docs/architecture.md)"


def test_imports_run_only_down_the_layers():
    wrong = []
    for m, targets in EDGES.items():
        a = _package(m)
        if a in (None, "lookout"):
            continue
        for t in targets:
            b = _package(t)
            if b in (None, "lookout") or a == b:
                if b in (None, "lookout") and t != m:
                    wrong.append(f"{m} imports the package {t} above it")
                continue
            if LAYER[b] >= LAYER[a]:
                wrong.append(f"{m} ({a}, layer {LAYER[a]}) imports {t} ({b}, layer {LAYER[b]})")
    assert not wrong, "\n".join(sorted(wrong))


def _circles(edges: dict[str, set[str]]) -> list[list[str]]:
    index, low, stack, on, found = {}, {}, [], set(), []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                found.append(sorted(comp))

    for v in edges:
        if v not in index:
            visit(v)
    return found


def test_no_import_circles():
    assert _circles(EDGES) == []


def test_the_circle_finder_finds_a_circle():
    edges = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _circles(edges) == [["a", "b", "c"]]


def test_modules_are_short_and_none_only_re_exports():
    long = [
        f"{m}: {n}"
        for m, p in MODULES.items()
        if (n := len(p.read_text().splitlines())) > MAX_LINES
    ]
    assert not long, f"over {MAX_LINES} lines: {long}"
    only = []
    for m, p in MODULES.items():
        if p.name == "__init__.py":
            continue
        body = ast.parse(p.read_text()).body
        kinds = {
            type(n)
            for n in body
            if not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant))
        }
        if kinds and kinds <= {ast.Import, ast.ImportFrom, ast.Assign}:
            assigns = [n for n in body if isinstance(n, ast.Assign)]
            if all(ast.unparse(n.targets[0]) == "__all__" for n in assigns):
                only.append(m)
    assert not only, f"modules that only re-export: {only}"


def test_pyproject_lists_every_package():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    on_disk = {m for m, p in MODULES.items() if p.name == "__init__.py"}
    assert {p for p in listed if p.startswith("and_dataset")} == on_disk


@pytest.mark.parametrize(
    "statement",
    [
        "from and_dataset import read_ingested, __version__",
        "from and_dataset.loader import ClipDataset, IterableClips, SampleConfig",
        "from and_dataset.shards.reader import AndDataset",
        "from and_dataset.lookout import Frame, LookOutPredictor",
        "from and_dataset.lookout import ModelConfig, build_model, pose_loss, register_predictor",
        "from and_dataset.blur import read_blur_records, frame_has_blur_record, unblurred_frames",
    ],
)
def test_public_names_import_as_documented(statement):
    exec(statement, {})
