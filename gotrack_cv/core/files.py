"""Reading input files with errors that name the file (:class:`~gotrack_cv.core.errors.InputFileError`)."""
from __future__ import annotations

import json
from pathlib import Path

from .errors import InputFileError


def need_file(path, what: str) -> Path:
    """``path`` as a Path; raises when it does not exist or is not a file (``what`` names it)."""
    p = Path(path)
    if not p.exists():
        raise InputFileError(f"{path}: {what} not found")
    if not p.is_file():
        raise InputFileError(f"{path}: {what} is not a file")
    return p


def read_json(path, what: str = "JSON file"):
    """The parsed JSON of ``path``; missing, binary or malformed files raise with the position."""
    p = need_file(path, what)
    try:
        return json.loads(p.read_text())
    except UnicodeDecodeError:
        raise InputFileError(f"{path}: {what} is not a text file") from None
    except json.JSONDecodeError as exc:
        raise InputFileError(f"{path}: malformed JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
