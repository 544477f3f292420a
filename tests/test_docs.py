"""The docs say how their numbers were made and cite only files the repository has.

- Every results section (``## `` or ``### ``) of docs/BENCHMARKS.md carries the command that made it, a
  line with ``python benchmarks/<script>.py ...`` naming a script that exists (or is marked as a one-off
  probe with its date and commit, a line ``One-off probe: 2026-12-16, commit abc1234 ...``), and a
  machine line with the CPU and the commit.
- The results page and the README stay short (40 KB, 15 KB), and every number of the README's
  headline table is one that docs/BENCHMARKS.md reports.
- A benchmark's ``--doc`` replaces its section by heading, keeps the page's format and refuses a
  working tree with uncommitted changes.
- Every repository path cited in README.md and docs/*.md (``gotrack_cv/...``, ``benchmarks/...``,
  ``tests/...``, ``examples/...``, ``docs/...``, ``models/...``, ``tools/...``) exists, and so does every bare
  ``name.py`` they cite in backticks (somewhere in the repository).
"""
import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ["README.md", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "docs").glob("*.md"))]
COMMAND = re.compile(r"python3? (benchmarks/[\w-]+\.py)")
PROBE = re.compile(r"one-off probe\W.*\b\d{4}-\d{2}-\d{2}\b.*\bcommit `?[0-9a-f]{7,40}\b", re.IGNORECASE)
REPO_PATH = re.compile(r"(?<![\w./~-])((?:gotrack_cv|benchmarks|tests|examples|docs|models|tools)/[\w./-]*\w)")
BARE_PY = re.compile(r"`([\w-]+\.py)\b")


MACHINE = re.compile(r"Machine: \d+ cores \(.+\).*commit `[0-9a-f]{7,40}(\+dirty)?`")
sys.path.insert(0, str(ROOT / "benchmarks"))
import common  # noqa: E402  (benchmarks/common.py)


def sections(text: str):
    """(title, body) of each ``## `` / ``### `` section, the body up to the next heading."""
    parts = re.split(r"^###? (.+)$", text, flags=re.MULTILINE)
    return list(zip(parts[1::2], parts[2::2]))


def results_sections(text: str):
    """The sections that hold a table of results."""
    return [(t, b) for t, b in sections(text) if re.search(r"^\|", b, re.M)]


def test_every_benchmark_section_says_how_it_was_made():
    text = (ROOT / "docs/BENCHMARKS.md").read_text()
    bad = []
    for title, body in results_sections(text):
        scripts = COMMAND.findall(body)
        if not (any((ROOT / s).is_file() for s in scripts) and MACHINE.search(body) or PROBE.search(body)):
            bad.append(title)
    assert not bad, ("docs/BENCHMARKS.md: these sections have no `python benchmarks/<script>.py ...` command line "
                     "naming an existing script and a 'Machine: N cores (CPU) ... commit `sha`' line (or a "
                     "'One-off probe: <YYYY-MM-DD>, commit <sha>' line): " + "; ".join(bad))


def test_results_page_and_readme_are_short_and_say_where_older_runs_are():
    page = (ROOT / "docs/BENCHMARKS.md").read_text()
    assert len(page.encode()) <= 40_000, f"docs/BENCHMARKS.md is {len(page.encode())} bytes (at most 40 KB)"
    readme = (ROOT / "README.md").read_bytes()
    assert len(readme) <= 15_000, f"README.md is {len(readme)} bytes (at most 15 KB)"
    assert "git log -p docs/BENCHMARKS.md" in page.split("\n## ")[0], "the page's top says where older runs live"


def test_readme_headline_numbers_are_the_results_pages():
    """Every number in the README's results table (the one under '## Results') is in docs/BENCHMARKS.md."""
    readme = (ROOT / "README.md").read_text()
    page = (ROOT / "docs/BENCHMARKS.md").read_text()
    block = readme.split("\n## Results", 1)[1].split("\n## ", 1)[0]
    rows = [ln for ln in block.split("\n") if ln.startswith("|") and not ln.startswith("|---")][1:]
    assert len(rows) >= 5, "the README's results table lost its rows"
    numbers = {n for ln in rows for n in re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", ln)}
    found = set(re.findall(r"(?<![\w.])\d+\.\d+(?![\w.])", page))
    assert numbers and not numbers - found, f"README numbers not in docs/BENCHMARKS.md: {sorted(numbers - found)}"


CITED_SECTION = re.compile(r'BENCHMARKS\.md, sections? ((?:"[^"]+"(?:,? and )?)+|[A-Z][^.;:()"]+)')


def test_cited_benchmark_sections_exist():
    """A 'docs/BENCHMARKS.md, section X' in the docs, the models' card or the code names a heading
    of the page (each part of X around '...' and ',' is in one heading), or the heading a script in
    benchmarks/ writes with --doc (a section whose run is still to be pasted)."""
    headings = re.findall(r"^###? (.+)$", (ROOT / "docs/BENCHMARKS.md").read_text(), re.M)
    headings += [h for p in (ROOT / "benchmarks").glob("*.py")
                 for h in re.findall(r'^HEADING\w* = "([^"]+)"', p.read_text(), re.M)]
    files = [ROOT / d for d in DOCS] + [ROOT / "models/README.md"] + sorted((ROOT / "gotrack_cv").rglob("*.py"))
    bad, n = [], 0
    for f in files:
        text = " ".join(re.sub(r"^\s*#\s?", "", f.read_text(), flags=re.M).split())   # comments joined, one line
        for m in CITED_SECTION.finditer(text):
            for cited in re.findall(r'"([^"]+)"', m.group(1)) or [m.group(1)]:
                parts = [p.strip(" .") for p in re.split(r"\.\.\.|,", cited) if p.strip(" .")]
                n += 1
                if not any(all(p in h for p in parts) for h in headings):
                    bad.append(f"{f.relative_to(ROOT)}: {cited!r}")
    assert n >= 8 and not bad, f"cited sections that docs/BENCHMARKS.md lacks: {bad}"


PAGE = """# Benchmarks

Intro.

## Task

What it measures.

### Run A (benchmarks/a.py)

- Command: `python benchmarks/a.py --doc x`

| old | a |
|---|---|

### Run B (benchmarks/b.py)

- Command: `python benchmarks/b.py`

| b |
|---|

## Other task

text
"""
BODY = ("- Command: `python benchmarks/a.py --doc x`\n- Machine: 2 cores (CPU); commit `abc1234`\n\nFirst:\n\n"
        "| one |\n|---|\n| 1 |\n\nSecond:\n\n| two |\n|---|\n| 2 |\n\nThird:\n\n| three |\n|---|\n| 3 |\n")


def test_doc_replaces_its_section_by_heading_and_keeps_the_page_format(tmp_path):
    page = tmp_path / "BENCH.md"
    page.write_text(PAGE)
    common.write_section(page, "Run A (benchmarks/a.py)", BODY, commit="abc1234")
    text = page.read_text()
    assert "### Run A (benchmarks/a.py)\n\n- Command" in text and "| old |" not in text
    assert "| one |" in text and "| two |" in text and "| three |" not in text and "Third" not in text
    assert text.index("| two |") < text.index("### Run B") < text.index("## Other task")   # neighbours kept
    assert "| b |" in text and "text" in text.split("## Other task")[1]
    common.write_section(page, "New run (benchmarks/c.py)", BODY, commit="abc1234")
    assert page.read_text().rstrip().endswith("| 2 |") and "\n## New run (benchmarks/c.py)\n" in page.read_text()


def test_doc_is_refused_on_a_dirty_tree(tmp_path):
    page = tmp_path / "BENCH.md"
    page.write_text(PAGE)
    with pytest.raises(SystemExit, match="uncommitted changes.*commit them"):
        common.write_section(page, "Run A (benchmarks/a.py)", BODY, commit="abc1234+dirty")
    assert page.read_text() == PAGE
    assert common.doc_argument(["--quick", "--doc", "docs/BENCHMARKS.md"]) == "docs/BENCHMARKS.md"
    assert common.doc_argument(["--doc=x.md"]) == "x.md" and common.doc_argument(["--doc", ""]) is None
    common.refuse_dirty_doc(None, "abc1234+dirty")          # no --doc: the run goes on
    with pytest.raises(SystemExit):
        common.refuse_dirty_doc("x.md", "abc1234+dirty")


def test_provenance_names_the_cpu_and_the_libraries():
    machine = common.provenance()["machine"]
    assert re.match(r"\d+ cores \(.+\)", machine) and "numpy " in machine and "OpenCV " in machine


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
