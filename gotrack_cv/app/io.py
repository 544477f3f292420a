"""Alias of :mod:`gotrack_cv.data.io` (moved there so that the library never imports app/); kept for one
release so that old imports still work, with a DeprecationWarning."""
import sys
import warnings

from ..data import io as _home

warnings.warn("gotrack_cv.app.io moved to gotrack_cv.data.io", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _home
