"""Exception hierarchy of gotrack_cv.

Every error raised for bad input derives from :class:`GoTrackError` and from the
matching built-in (``ValueError`` / ``TypeError`` / ``FileNotFoundError``), so callers can
catch either.  Tracking failure is never an exception: it is ``ok=False``.
"""


class GoTrackError(Exception):
    """Base class of all gotrack_cv errors."""


class InvalidInputError(GoTrackError, ValueError):
    """An argument has the wrong value (shape, range, non-finite numbers...)."""


class InvalidTypeError(GoTrackError, TypeError):
    """An argument has the wrong type or dtype."""


class ModelFileError(GoTrackError, ValueError):
    """A mesh or ONNX file is missing, unreadable or does not follow the expected contract."""


class InputFileError(GoTrackError, ValueError):
    """An input file (camera, pose, video, images) is missing, unreadable or malformed; the
    message starts with the file's path."""
