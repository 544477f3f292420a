"""Helpers shared by the benchmark scripts: provenance, markdown tables, docs/BENCHMARKS.md sections."""
from __future__ import annotations

import datetime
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


def git_commit() -> str:
    """Short hash of HEAD, with ``+dirty`` when the working tree has uncommitted changes."""
    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    head = git("rev-parse", "--short", "HEAD") or "unknown"
    return head + ("+dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def provenance() -> dict:
    """Command line, machine, date and commit of this run."""
    cpu = next((ln.split(":", 1)[1].strip() for ln in open("/proc/cpuinfo") if ln.startswith("model name")),
               platform.processor()) if os.path.exists("/proc/cpuinfo") else platform.processor()
    return dict(command="python " + " ".join(shlex.quote(a) for a in sys.argv),
                machine=f"{os.cpu_count()} cores ({cpu}), {platform.system()}, Python {platform.python_version()}, "
                        f"load average at start {os.getloadavg()[0]:.1f}",
                date=datetime.date.today().isoformat(), commit=git_commit())


def markdown_table(header: list[str], rows: list[list]) -> str:
    """A GitHub markdown table; floats are printed as given (format them before)."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def write_section(path, heading: str, body: str) -> None:
    """Replace (or append) the ``## heading`` section of the markdown file ``path``, up to the
    next ``## `` heading, leaving the other sections untouched."""
    path = Path(path)
    text = path.read_text() if path.exists() else DOC_HEADER
    section = f"## {heading}\n\n{body.strip()}\n\n"
    pat = re.compile(rf"^## {re.escape(heading)}\n.*?(?=^## |\Z)", re.S | re.M)
    text = pat.sub(lambda _: section, text, count=1) if pat.search(text) else text.rstrip() + "\n\n" + section
    path.write_text(text.rstrip() + "\n")


def publish(doc, heading: str, notes: list[str], tables: list[str]) -> str:
    """Body of a results section: command, machine, date and commit, then ``notes`` (one bullet
    each) and ``tables``; printed, and written to the ``## heading`` section of ``doc`` if given."""
    prov = provenance()
    lines = [f"- Command: `{prov['command']}`",
             f"- Machine: {prov['machine']}; date {prov['date']}; commit `{prov['commit']}`"]
    body = "\n".join(lines + [f"- {n}" for n in notes]) + "\n\n" + "\n\n".join(tables) + "\n"
    print(body)
    if doc:
        write_section(doc, heading, body)
    return body
