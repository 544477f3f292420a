"""Name -> factory tables for plug-ins (flow backends, matchers, and any future kind).

A :class:`Registry` maps a lower-case name to a factory plus preset keyword arguments (the
"named preset" of hloc's confs: ``register("dis", DISFlow, preset="ultrafast", finest_scale=0)``).
:meth:`Registry.create` calls ``factory(**{**preset, **kwargs})``, merging dict-valued options
one level deep, so ``create("flow+contour", flow={"stride": 3})`` keeps the preset's
``flow={"shading": False}`` and adds ``stride``.  Objects that already are of the kind pass
through unchanged.
"""
from __future__ import annotations

from typing import Any, Callable

from .errors import InvalidInputError


def merge_options(preset: dict, kwargs: dict) -> dict:
    """``{**preset, **kwargs}``, except that a dict value in both is merged (kwargs win)."""
    out = dict(preset)
    for k, v in kwargs.items():
        out[k] = {**out[k], **v} if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


class Registry:
    """Selectable-by-name plug-ins of one ``kind``.

    ``kind`` and ``noun`` word the errors (``"flow: unknown backend 'x'; available: [...]"``);
    ``accepts(obj)`` says whether a non-string spec already is a plug-in of this kind (it is
    returned as is); ``expects`` describes such an object in the error for anything else.
    """

    def __init__(self, kind: str, noun: str, accepts: Callable[[Any], bool], expects: str):
        self.kind, self.noun, self.accepts, self.expects = kind, noun, accepts, expects
        self._entries: dict[str, tuple[Callable[..., Any], dict]] = {}

    def register(self, name: str, factory: Callable[..., Any], /, **preset) -> None:
        """Make ``factory(**preset, **kwargs)`` selectable as ``name`` (case-insensitive)."""
        if not isinstance(name, str) or not name or not callable(factory):
            raise InvalidInputError(f"{self.kind}: register needs a name and a callable factory, "
                                    f"got {name!r}, {factory!r}")
        self._entries[name.lower()] = (factory, preset)

    def available(self) -> list[str]:
        """Registered names, sorted."""
        return sorted(self._entries)

    def create(self, spec, /, **kwargs):
        """A plug-in from a registered name (``kwargs`` override the preset) or an object that
        :attr:`accepts` says is one already (returned unchanged, ``kwargs`` ignored)."""
        if not isinstance(spec, str):
            if self.accepts(spec):
                return spec
            raise InvalidInputError(f"{self.kind}: expected a {self.noun} name or {self.expects}, got {spec!r}")
        if spec.lower() not in self._entries:
            raise InvalidInputError(f"{self.kind}: unknown {self.noun} {spec!r}; available: {self.available()}")
        factory, preset = self._entries[spec.lower()]
        return factory(**merge_options(preset, kwargs))
