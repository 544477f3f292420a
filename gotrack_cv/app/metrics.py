"""Alias of :mod:`gotrack_cv.core.metrics` (moved there so that the library never imports app/); kept for one
release so that old imports still work, with a DeprecationWarning."""
import sys
import warnings

from ..core import metrics as _home

warnings.warn("gotrack_cv.app.metrics moved to gotrack_cv.core.metrics", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _home
