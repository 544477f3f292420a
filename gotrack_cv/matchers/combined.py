"""Several matchers' matches concatenated (e.g. flow for texture + contour for the silhouette)."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..core.errors import InvalidInputError
from .base import Matcher, Matches, Template, create_matcher


class CombinedMatcher(Matcher):
    """Concatenated matches of several matchers, e.g. dense flow (texture) + contour (silhouette),
    or XFeat (large errors) + flow (precision).

    ``matchers``: names (resolved now with :func:`~gotrack_cv.matchers.create_matcher`) or
    Matcher instances; ``options[name]`` (keyword arguments named after the parts) is the
    options dict for the matcher called ``name``.  ``n_candidates`` of the result: sum over the
    parts of max(n_candidates, matches).
    """

    @dataclass
    class Params:
        matchers: tuple = ("xfeat", "flow")  # the parts: names in available_matchers() or Matcher instances
        options: dict = field(default_factory=dict)  # {part name: that matcher's options}

    def __init__(self, matchers=("xfeat", "flow"), **options):
        self.params = self.Params(tuple(matchers), options)
        names = [m.lower() for m in matchers if isinstance(m, str)]
        if set(options) - set(names):
            raise InvalidInputError(f"matcher kwargs {sorted(set(options) - set(names))} name no matcher in {names}")
        self.matchers = [create_matcher(m, **options.get(m.lower(), {})) if isinstance(m, str) else create_matcher(m)
                         for m in matchers]
        self.name = "+".join(m.name for m in self.matchers)

    def match(self, template: Template, crop_bgr: np.ndarray) -> Matches:
        return Matches.concat([m.match(template, crop_bgr) for m in self.matchers])
