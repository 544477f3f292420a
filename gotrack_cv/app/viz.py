"""Alias of :mod:`gotrack_cv.viz` (moved there so that the library never imports app/); kept for one
release so that old imports still work, with a DeprecationWarning."""
import sys
import warnings

from .. import viz as _home

warnings.warn("gotrack_cv.app.viz moved to gotrack_cv.viz", DeprecationWarning, stacklevel=2)
sys.modules[__name__] = _home
