"""The one check of ``Params`` dataclasses: every rule names its field, every failure names the
field, what it expects and what it got (``PoseEstimator.Params.top_k: expected >= 0, got -1``).

Call it from a ``Params.__post_init__`` (so a bad value fails where it was written, and again on
``dataclasses.replace``)::

    def __post_init__(self):
        check_params(self, at_least={"top_k": 0, "box_px": 16}, choices={"method": METHODS})

Besides the rules given, every field whose default is a dataclass instance (a nested ``Params``)
must hold an instance of that class: ``retrieval={"box_px": 64}`` fails with a message naming
``retrieval`` instead of an AttributeError deep inside a run.  ``None`` passes every rule (in
these settings it means "the default" or "off").
"""
from __future__ import annotations

import dataclasses
import math
import numbers

from .errors import InvalidInputError, InvalidTypeError


def _number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v)


def check_params(params, *, at_least: dict | None = None, positive=(), ratio=(), choices: dict | None = None,
                 kinds: dict | None = None, where: str | None = None) -> None:
    """Raise :class:`InvalidInputError` (:class:`InvalidTypeError` for a nested ``Params`` of the
    wrong type) for the first field of the dataclass ``params`` that breaks its rule:

    - ``at_least`` {field: minimum}: a finite number >= minimum;
    - ``positive`` (field names): a finite number > 0;
    - ``ratio`` (field names): a number in (0, 1];
    - ``choices`` {field: allowed values}: one of them;
    - ``kinds`` {field: class}: an instance of it (for nested settings whose default is None).

    ``where`` starts each message (default: the class's qualified name, e.g. ``PoseEstimator.Params``)."""
    where = where or type(params).__qualname__
    for f in dataclasses.fields(params):
        v = getattr(params, f.name)
        if f.default_factory is not dataclasses.MISSING and v is not None:
            default = f.default_factory()
            if dataclasses.is_dataclass(default) and not isinstance(v, type(default)):
                raise InvalidTypeError(f"{where}.{f.name}: expected {type(default).__qualname__}, "
                                       f"got {type(v).__qualname__}")
    for name, cls in (kinds or {}).items():
        v = getattr(params, name)
        if v is not None and not isinstance(v, cls):
            raise InvalidTypeError(f"{where}.{name}: expected {cls.__qualname__} or None, got {type(v).__qualname__}")
    for name, lo in (at_least or {}).items():
        v = getattr(params, name)
        if v is not None and not (_number(v) and v >= lo):
            raise InvalidInputError(f"{where}.{name}: expected a number >= {lo:g}, got {v!r}")
    for name in positive:
        v = getattr(params, name)
        if v is not None and not (_number(v) and v > 0):
            raise InvalidInputError(f"{where}.{name}: expected a positive number, got {v!r}")
    for name in ratio:
        v = getattr(params, name)
        if v is not None and not (_number(v) and 0 < v <= 1):
            raise InvalidInputError(f"{where}.{name}: expected a ratio in (0, 1], got {v!r}")
    for name, allowed in (choices or {}).items():
        v = getattr(params, name)
        if v not in allowed:
            raise InvalidInputError(f"{where}.{name}: expected one of {', '.join(map(repr, allowed))}, got {v!r}")
