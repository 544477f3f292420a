"""Helpers shared by the benchmark scripts: provenance, markdown tables, docs/BENCHMARKS.md sections.

A script run with ``--doc FILE`` writes its section into FILE (``write_section``): the section under its
heading (``## `` or ``### ``) is replaced, the others are left alone, and only the notes and the first
``DOC_TABLES`` tables go into the page (every table is printed). ``--doc`` is refused on a working tree with
uncommitted changes, before the run starts, so that the commit a section names is the code that made it.
"""
from __future__ import annotations

import datetime
import importlib.metadata
import os
import platform
import re
import shlex
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
DOC_HEADER = ("# Benchmarks\n\nResults written by the scripts in `benchmarks/` (each section names its "
              "script, command, machine, date and commit; numbers are pasted by the scripts, not by hand).\n")
DOC_TABLES = 2           # tables of a run that go into the page (the rest are printed only)
LIBRARIES = {"numpy": ("numpy",), "OpenCV": ("opencv-contrib-python-headless", "opencv-python-headless",
             "opencv-contrib-python", "opencv-python"), "Open3D": ("open3d-cpu", "open3d"),
             "onnxruntime": ("onnxruntime",), "SciPy": ("scipy",)}


def git_commit() -> str:
    """Short hash of HEAD, with ``+dirty`` when the working tree has uncommitted changes."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def doc_argument(argv: list[str]) -> str | None:
    """The value of ``--doc`` in a command line (None when absent or empty)."""
    for i, a in enumerate(argv):
        if a == "--doc" and i + 1 < len(argv):
            return argv[i + 1] or None
        if a.startswith("--doc="):
            return a.split("=", 1)[1] or None
    return None


def refuse_dirty_doc(doc, commit: str) -> None:
    """Stop (SystemExit: the message, exit status 1) when a section would be written from a working tree with
    uncommitted changes: its commit would not be the code that made its numbers."""
    if doc and commit.endswith("+dirty"):
        raise SystemExit(
            f"benchmarks: --doc {doc}: the working tree has uncommitted changes (commit {commit}); commit them "
            "(or stash them) and run again, so that the section's commit is the code that made its numbers. "
            "Without --doc the script runs and prints its results.")


def library_versions() -> str:
    """Versions of the libraries the numbers depend on, e.g. ``numpy 1.26.4, OpenCV 4.10.0, ...``."""
    out = []
    for name, dists in LIBRARIES.items():
        for d in dists:
            try:
                out.append(f"{name} {importlib.metadata.version(d)}")
                break
            except importlib.metadata.PackageNotFoundError:
                continue
    return ", ".join(out)


def provenance() -> dict:
    """Command line, machine (CPU model, Python and library versions), date and commit of this run."""
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
               platform.processor()) if os.path.exists("/proc/cpuinfo") else platform.processor()
    return dict(command="python " + " ".join(shlex.quote(a) for a in sys.argv),
                machine=f"{os.cpu_count()} cores ({cpu}), {platform.system()}, Python {platform.python_version()}, "
                        f"{library_versions()}, load average at start {os.getloadavg()[0]:.1f}",
                date=datetime.date.today().isoformat(), commit=git_commit())


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub markdown table; floats are printed as given (format them before)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def first_tables(body: str, n: int = DOC_TABLES) -> str:
    """``body`` up to the end of its ``n``-th markdown table (all of it when it has fewer)."""
    lines, seen, in_table = body.strip().split("\n"), 0, False
    for i, ln in enumerate(lines):
        is_row = ln.startswith("|")
        if in_table and not is_row:
            seen += 1
            if seen == n:
                return "\n".join(lines[:i]).rstrip()
        in_table = is_row
    return "\n".join(lines).rstrip()


def write_section(path, heading: str, body: str, commit: str | None = None) -> None:
    """Replace the section titled ``heading`` (a ``## `` or ``### `` heading, up to the next heading of
    the same or a higher level) of the markdown file ``path`` with ``body`` cut to its first
    ``DOC_TABLES`` tables, or append it as a ``## `` section; the other sections are untouched.
    Refused (SystemExit) when the working tree has uncommitted changes."""
    refuse_dirty_doc(str(path), git_commit() if commit is None else commit)
    path = Path(path)
    text = path.read_text() if path.exists() else DOC_HEADER
    head = re.compile(rf"^(#{{2,3}}) {re.escape(heading)}[ \t]*$", re.M).search(text)
    if head is None:
        path.write_text(text.rstrip() + f"\n\n## {heading}\n\n{first_tables(body)}\n")
        return
    level = len(head.group(1))
    nxt = re.compile(rf"^#{{2,{level}}} ", re.M).search(text, head.end())
    end = nxt.start() if nxt else len(text)
    section = f"{head.group(1)} {heading}\n\n{first_tables(body)}\n\n"
    path.write_text((text[:head.start()] + section + text[end:]).rstrip() + "\n")


def publish(doc, heading: str, notes: list[str], tables: list[str]) -> str:
    """Body of a results section: command, machine, date and commit, then ``notes`` (one bullet
    each) and ``tables``; printed, and written to the ``heading`` section of ``doc`` if given."""
    prov = provenance()
    lines = [f"- Command: `{prov['command']}`",
             f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`"]
    body = "\n".join(lines + [f"- {n}" for n in notes]) + "\n\n" + "\n\n".join(tables) + "\n"
    print(body)
    if doc:
        write_section(doc, heading, body, commit=prov["commit"])
    return body


if doc_argument(sys.argv[1:]) and Path(sys.argv[0]).resolve().parent == ROOT / "benchmarks":
    refuse_dirty_doc(doc_argument(sys.argv[1:]), git_commit())     # before the run, not after it
