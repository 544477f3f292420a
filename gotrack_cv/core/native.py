"""Console output of native libraries (RPly, ASSIMP, FFmpeg), captured instead of printed."""
from __future__ import annotations

import contextlib
import os
import re
import sys
import tempfile

_ANSI = re.compile(r"\x1b\[[0-9;]*m")


@contextlib.contextmanager
def captured_native_output(fds=(2,)):
    """Captures what native code writes to the file descriptors ``fds`` (2 = stderr, 1 = stdout)
    while the block runs; yields a list that receives the non-empty lines (ANSI colour codes
    removed) on exit.  Process-wide while it runs: keep the block short."""
    lines: list[str] = []
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    with contextlib.ExitStack() as stack:
        tmps = []
        for fd in fds:
            tmp = stack.enter_context(tempfile.TemporaryFile())
            saved = os.dup(fd)
            os.dup2(tmp.fileno(), fd)
            tmps.append((fd, saved, tmp))
        try:
            yield lines
        finally:
            for fd, saved, tmp in tmps:
                os.dup2(saved, fd)
                os.close(saved)
                tmp.seek(0)
                text = _ANSI.sub("", tmp.read().decode("utf-8", "replace"))
                lines.extend(ln.strip() for ln in text.splitlines() if ln.strip())
