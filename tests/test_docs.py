"""The docs say how their numbers were made and cite only files the repository has.

- Every ``## `` section of docs/BENCHMARKS.md carries the command that made it, a line with
  ``python benchmarks/<script>.py ...`` naming a script that exists, or is marked as a one-off
  probe with its date and commit (a line ``One-off probe: 2026-12-16, commit abc1234 ...``).
- Every repository path cited in README.md and docs/*.md (``gotrack_cv/...``, ``benchmarks/...``,
  ``tests/...``, ``examples/...``, ``docs/...``, ``models/...``, ``tools/...``) exists, and so does every bare
  ``name.py`` they cite in backticks (somewhere in the repository).
"""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
COMMAND = re.compile(r"python3? (benchmarks/[\w-]+\.py)")
PROBE = re.compile(r"one-off probe\W.*\b\d{4}-\d{2}-\d{2}\b.*\bcommit `?[0-9a-f]{7,40}\b", re.IGNORECASE)
REPO_PATH = re.compile(r"(?<![\w./~-])((?:gotrack_cv|benchmarks|tests|examples|docs|models|tools)/[\w./-]*\w)")
BARE_PY = re.compile(r"`([\w-]+\.py)\b")


def sections(text: str):
    """(title, body) of each ``## `` section."""
    parts = re.split(r"^## (.+)$", text, flags=re.MULTILINE)
    return list(zip(parts[1::2], parts[2::2]))


def test_every_benchmark_section_says_how_it_was_made():
    text = (ROOT / "docs/BENCHMARKS.md").read_text()
    bad = []
    for title, body in sections(text):
        scripts = COMMAND.findall(body)
        if not (any((ROOT / s).is_file() for s in scripts) or PROBE.search(body)):
            bad.append(title)
    assert not bad, ("docs/BENCHMARKS.md: these sections have no `python benchmarks/<script>.py ...` command line "
                     "naming an existing script (or a 'One-off probe: <YYYY-MM-DD>, commit <sha>' line): "
                     + "; ".join(bad))


@pytest.mark.parametrize("doc", DOCS)
def test_docs_cite_only_files_the_repo_has(doc):
    text = (ROOT / doc).read_text()
    missing = sorted({p for p in REPO_PATH.findall(text) if not (ROOT / p.split("#")[0]).exists()})
    known = {p.name for p in ROOT.rglob("*.py") if ".git" not in p.parts}
    missing += sorted({f for f in BARE_PY.findall(text) if f not in known})
    assert not missing, f"{doc} cites files the repository does not have: {', '.join(missing)}"


def test_the_checks_catch_what_they_look_for():
    """The rules themselves: a section without a command fails, a probe line passes, a cited
    path that does not exist is found."""
    assert COMMAND.findall("- Command: `python benchmarks/refine_real.py --quick`") == ["benchmarks/refine_real.py"]
    assert not COMMAND.findall("- Written to /tmp/x.md and pasted")
    assert PROBE.search("One-off probe: 2026-12-16, commit `27274e9`, by hand")
    assert not PROBE.search("One-off probe, some day")
    assert REPO_PATH.findall("see `gotrack_cv/cues/silhouette.py` and ~/.cache/gotrack_cv/data") == [
        "gotrack_cv/cues/silhouette.py"]
    assert BARE_PY.findall("the old `silhouette.py` cue") == ["silhouette.py"]
