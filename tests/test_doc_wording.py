"""The user docs state what the product does and what was measured: no project-milestone
wording (issues, targets met or not), and every bench script they cite for a number exists."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
MILESTONE = re.compile(
    r"\bthe issue\b|\bissue's\b|\bthe target\b|\btargets? (?:is|are) (?:met|not met|reached)"
    r"|^#+ Targets\b|\bwhat the targets ask\b|\bof the target\b|\(target [\d.]"
    r"|[\d.]+x target\b|-per-core target\b",
    re.I | re.M,
)


def test_no_doc_states_milestones():
    found = [
        f"{path.relative_to(ROOT)}:{text.count(chr(10), 0, m.start()) + 1}: {m.group(0)!r}"
        for path in DOCS
        for text in [path.read_text()]
        for m in MILESTONE.finditer(text)
    ]
    assert not found, "milestone wording in the docs:\n" + "\n".join(found)


def test_every_bench_script_the_docs_cite_exists():
    cited = {
        (path.relative_to(ROOT), name)
        for path in DOCS
        for name in re.findall(r"\bbench/[\w/]+\.py\b", path.read_text())
    }
    assert len(cited) > 10  # the scan finds the citations
    missing = [f"{doc}: {name}" for doc, name in sorted(cited) if not (ROOT / name).is_file()]
    assert not missing, "cited but not in bench/:\n" + "\n".join(missing)
