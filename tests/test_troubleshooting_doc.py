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
# own messages, the `check` table's cells, and messages a helper assembles from parts
# defined elsewhere. Each was checked by hand against the code (2026-12-25); the value
# names the code that assembles it ("<file>:<name>", then how), which
# test_every_allow_listed_row_names_its_code checks exists. Add none without checking it.
CHECK = "and_dataset/ingest/check.py:format_report"  # "  <check>  <result>  <detail>"
INFO = "and_dataset/shards/meta.py:info_problems"  # "<field> is <v>, not <INFO_FIELDS' what>"
NOT_LITERAL = {
    "entry <n>: split must be one of train, val, test, got '<split>'": (
        "and_dataset/sources/manifest.py:_entry, the problem from core/checks.py split_problem"
    ),
    "entry <n>: split must be one of train, val, test, got '<s>'": (
        "and_dataset/interop/release_import.py:read_session_manifest, with split_problem"
    ),
    "give --embed-frames or --format {embed-frames,lerobot,lookout-release,vint,hub}": (
        "cli/segment_cmd.py:export, the formats joined from EXPORT_FORMATS"
    ),
    "cannot read online calibration: <reason>": (
        "and_dataset/sources/mps.py:_read_rows, 'cannot read {what}: ...'"
    ),
    "device_T_cpf is not a 4x4 matrix (<reason>)": (
        "and_dataset/sources/folder.py:_rigid, '{key} is not a 4x4 matrix'"
    ),
    "Invalid value for '--min-coverage': <x> is not in the range 0<=x<=1": (
        "cli/common.py:FRACTION, click's range message"
    ),
    "Invalid value for '--workers': <n> is not in the range 1<=x<=256.": (
        "cli/common.py:WORKERS, click's range message"
    ),
    "Invalid value for '--threads': <n> is not in the range 1<=x<=256.": (
        "cli/common.py:WORKERS, click's range message"
    ),
    "Invalid value for '--clips': 0 is not in the range x>=1": (
        "cli/common.py:COUNT, click's range message"
    ),
    "vrs health warn <config>: fail; failed <check> <value> (needs <op> <limit>)": (
        f"{CHECK}, the detail from check_health"
    ),
    "mps summary FAIL <stage> <status> (<errors>)": f"{CHECK}, the detail from check_summary",
    "readable FAIL <path>: <message>": f"{CHECK}, the detail from check_entry",
    "point cloud FAIL <message>": f"{CHECK}, the detail from _read",
    "eye gaze FAIL <message>": f"{CHECK}, the detail from _read",
    "cannot read the shard from the server (the server does not answer range requests (200 "
    "with the whole file instead of 206 with the range asked for); ...)": (
        "and_dataset/shards/reader.py:shard_reads, the reason from storage/remote.py"
    ),
    "<rec>.fps is <v>, not a frame rate (a number above 0 and at most 1000)": (
        "and_dataset/shards/meta.py:recordings_problems, the bound from MAX_FPS"
    ),
    "image.encoding is 5, not 'jpeg' (the frames are JPEGs)": INFO,
    "clip.<step_s|span_s|stride_s> is <v>, not a time in seconds ...": INFO,
    "depth.unit_m is <v>, not a length in metres ...": INFO,
    "depth.frames is <v>, not a count": INFO,
    "privacy.<field> is <v>, not counts by name": INFO,
    "<dataset>: no split <name> (splits are train, val, test)": (
        "and_dataset/shards/reader.py:clips, the splits joined from SPLITS"
    ),
    "<shard>: no depth_png column (schema before 1.2)": (
        "and_dataset/loader/frame_cache.py:_read_group, the column from DEPTH_SHARD_COLUMN"
    ),
    "--plates runs in openvino or onnxruntime, not opencv": (
        "cli/blur_cmd.py:_spec, the runtimes joined from PLATE_RUNTIMES"
    ),
    "image_mean ... is not 3 finite numbers": (
        "and_dataset/lookout/evaluate/people_model_files.py:_numbers"
    ),
    "image_std ... is not 3 positive finite numbers": (
        "and_dataset/lookout/evaluate/people_model_files.py:_numbers"
    ),
    "<run>/metrics.csv: cannot write the run's metrics (<reason>)": (
        "and_dataset/lookout/train/curves.py:writing, 'what' from metrics_csv.py"
    ),
    "<run>/curves.png: cannot write the run's curves (<reason>)": (
        "and_dataset/lookout/train/curves.py:writing, 'what' from metrics_csv.py"
    ),
    "<run>/tensorboard: cannot write the run's tensorboard logs (<reason>)": (
        "and_dataset/lookout/train/curves.py:writing, 'what' from curves.py"
    ),
    "... (and the dataset stores none for this frame)": (
        "and_dataset/lookout/evaluate/people.py:_read, '... stores {why})'"
    ),
    "Mask2Former segmentation model folder does not exist": (
        "and_dataset/lookout/evaluate/people_models.py:_model_type, '{what} folder ...'"
    ),
    "is a <type> model, not a metric depth model (depth_anything, depth_pro)": (
        "and_dataset/lookout/evaluate/people_models.py:_model_type, the types from DEPTH_TYPES"
    ),
    "is a <type> model, not a Mask2Former segmentation model (mask2former)": (
        "and_dataset/lookout/evaluate/people_models.py:_model_type, the types from SEG_TYPES"
    ),
    "gravity_world must not be zero (it gives the world's down direction)": (
        "and_dataset/lookout/deploy/inputs.py:check_vector, '{name} must not be zero ...'"
    ),
    "translation (<x>, <y>, <z>) m lies beyond 1e+06 m": (
        "and_dataset/interop/release.py:read_extrinsic, the bound from MAX_WORLD_M"
    ),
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
    assert not set(NOT_LITERAL) - listed, (
        f"allow-listed but no longer in the doc: {set(NOT_LITERAL) - listed}"
    )


def test_every_allow_listed_row_names_its_code():
    """Each ``NOT_LITERAL`` entry names a file of the sources and a function or constant
    defined in it: the code that assembles the row's message."""
    wrong = []
    for message, where in NOT_LITERAL.items():
        path, _, name = where.split(",")[0].partition(":")
        source = (ROOT / path).read_text() if (ROOT / path).is_file() else ""
        if not re.search(rf"^\s*(def {re.escape(name)}\(|{re.escape(name)} = )", source, re.M):
            wrong.append(f"{message!r}: {where!r}")
    assert not wrong, "allow-listed rows naming no code:\n" + "\n".join(wrong)
