"""docs/troubleshooting.md lists every user-facing error message the code can raise."""

from __future__ import annotations

import ast
import re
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


def _templates() -> list[list[str | None]]:
    """Every string expression of the sources as its literal parts, None for a placeholder
    (an f-string's ``{...}``, or a non-literal operand of ``+``)."""

    def parts(node):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            return [node.value]
        if isinstance(node, ast.JoinedStr):
            return [v.value if isinstance(v, ast.Constant) else None for v in node.values]
        if isinstance(node, ast.BinOp) and isinstance(node.op, ast.Add):
            left, right = parts(node.left), parts(node.right)
            return None if left is None and right is None else (left or [None]) + (right or [None])
        return None

    found = []
    for path in SOURCES:
        inner: set[int] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            ps = None if id(node) in inner else parts(node)
            if not ps or not any(ps):
                continue
            inner |= {id(n) for n in ast.walk(node)}
            merged: list[str | None] = []
            for p in ps:  # adjacent literals joined, adjacent placeholders one
                if merged and (p is None) == (merged[-1] is None):
                    merged[-1] = None if p is None else merged[-1] + p
                else:
                    merged.append(p)
            found.append(["", *merged, ""] if None in merged else merged)
    return found


def _window_patterns(literals: list[str]) -> list[re.Pattern]:
    """Regexes for every run of a template's text from inside one literal to inside a
    later one, each placeholder a group: a piece of a doc message matches one if it is
    part of a message the template can print."""

    def suffixes(s: str) -> str:  # any end of s, empty included
        out = ""
        for ch in s[-120:]:
            out = f"(?:{out}{re.escape(ch)})?"
        return out

    def prefixes(s: str) -> str:  # any start of s, empty included
        out = ""
        for ch in reversed(s[:120]):
            out = f"(?:{re.escape(ch)}{out})?"
        return out

    return [
        re.compile(
            suffixes(literals[i])
            + "".join(f"(.+?){re.escape(x)}" for x in literals[i + 1 : j])
            + "(.+?)"
            + prefixes(literals[j]),
            re.S,
        )
        for i in range(len(literals))
        for j in range(i + 1, len(literals))
    ]


def _printable_by_code(piece: str, literals: str, templates) -> bool:
    """Whether ``piece`` of a doc message is in a string literal of the code, or is part of
    what an f-string (or ``+``) prints with its placeholders filled in, the literal text
    making at least half of it (so that a placeholder cannot stand for the whole)."""
    if piece in literals:
        return True
    for template in templates:
        parts = [p for p in template if p is not None]
        if not any(len(p.strip()) >= 4 and p.strip() in piece for p in parts):
            continue
        for pattern in _window_patterns(parts):
            m = pattern.fullmatch(piece)
            if m:
                literal = len(piece) - sum(len(g) for g in m.groups())
                if literal >= 8 and 2 * literal >= len(piece):
                    return True
    return False


# Doc messages the scan cannot tie to the code's text although they are printed: click's
# own messages, the `check` table's verdict cells, and messages a helper composes from
# names defined elsewhere. Each was on the list when the reverse check was added
# (2026-12-25), not yet reviewed one by one: remove an entry once its row is checked (or
# fixed) by hand; add none without that.
NOT_LITERAL = {
    "entry <n>: split must be one of train, val, test, got '<split>'",
    "give --embed-frames or --format {embed-frames,lerobot,lookout-release,vint,hub}",
    "cannot read online calibration: <reason>",
    "device_T_cpf is not a 4x4 matrix (<reason>)",
    "Invalid value for '--min-coverage': <x> is not in the range 0<=x<=1",
    "vrs health warn <config>: fail; failed <check> <value> (needs <op> <limit>)",
    "mps summary FAIL <stage> <status> (<errors>)",
    "readable FAIL <path>: <message>",
    "point cloud FAIL <message>",
    "eye gaze FAIL <message>",
    "cannot read the shard from the server (the server does not answer range requests (200 "
    "with the whole file instead of 206 with the range asked for); ...)",
    "<rec>.fps is <v>, not a frame rate (a number above 0 and at most 1000)",
    "image.encoding is 5, not 'jpeg' (the frames are JPEGs)",
    "<name>.step_frames is <v>, not a count",
    "clip.<step_s|span_s|stride_s> is <v>, not a time in seconds ...",
    "depth.unit_m is <v>, not a length in metres ...",
    "depth.frames is <v>, not a count",
    "privacy.<field> is <v>, not counts by name",
    "<dataset>: no split <name> (splits are train, val, test)",
    "<shard>: no depth_png column (schema before 1.2)",
    "predictions file has no and.T2 in its metadata",
    "--plates runs in openvino or onnxruntime, not opencv",
    "Invalid value for '--workers': <n> is not in the range 1<=x<=256.",
    "and-train demo --threads",
    "image_mean ... is not 3 finite numbers",
    "image_std ... is not 3 positive finite numbers",
    "model.grid_min_m must be 3 numbers, got <value>",
    "... unexpected tensor(s) ...",
    "build one with \\",
    "... which model '<name>' takes ...",
    "<run>/metrics.csv: cannot write the run's metrics (<reason>)",
    "<run>/curves.png: cannot write the run's curves (<reason>)",
    "<run>/tensorboard: cannot write the run's tensorboard logs (<reason>)",
    "... (and the dataset stores none for this frame)",
    "Mask2Former segmentation model folder does not exist",
    "is a <type> model, not a metric depth model (depth_anything, depth_pro)",
    "is a <type> model, not a Mask2Former segmentation model (mask2former)",
    "exists and is not a people annotation; ...",
    "gravity_world must not be zero (it gives the world's down direction)",
    "world_T_camera must be a finite (4, 4) pose, got <shape>",
    "Invalid value for '--clips': 0 is not in the range x>=1",
    "translation (<x>, <y>, <z>) m lies beyond 1e+06 m",
    "entry <n>: split must be one of train, val, test, got '<s>'",
    "expected one 16-bit channel, got <shape> <dtype>",
}


def doc_messages() -> list[tuple[int, str, list[str]]]:
    """(line, message, its pieces) of every backquoted message in the first column of a
    troubleshooting.md table row; pieces are split at ``<placeholders>``, ``...`` and the
    ``: ``/``; `` joints where the code composes a message from parts."""
    found = []
    lines = (ROOT / "docs" / "troubleshooting.md").read_text().splitlines()
    for number, line in enumerate(lines, 1):
        if not line.startswith("| `"):
            continue
        for message in re.findall(r"`([^`]+)`", line.split(" | ")[0][2:]):
            message = message.replace("\\|", "|")
            pieces = re.split(r"<[^>]*>|\.\.\.|…|: |; ", message)
            pieces = [p.strip(" ;:,()") for p in pieces]
            if pieces := [p for p in pieces if len(p) >= 12]:
                found.append((number, message, pieces))
    return found


def test_every_troubleshooting_row_is_a_message_the_code_prints():
    """The reverse of the test above: a row whose message no code prints any more (the
    message was reworded or removed) is stale and misleads whoever looks it up."""
    templates = _templates()
    literals = "\n".join(p for t in templates for p in t if p)
    rows = doc_messages()
    assert len(rows) > 500  # the scan finds the rows
    stale = [
        f"line {n}: {message!r}"
        for n, message, pieces in rows
        if message not in NOT_LITERAL
        and not any(_printable_by_code(p, literals, templates) for p in pieces)
    ]
    assert not stale, "no code prints these docs/troubleshooting.md rows:\n" + "\n".join(stale)
    listed = {m for _, m, _ in rows}
    assert not NOT_LITERAL - listed, (
        f"allow-listed but no longer in the doc: {NOT_LITERAL - listed}"
    )
