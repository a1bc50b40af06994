"""The one exception hierarchy of usdibl.

Everything a user can cause (a bad manifest, a missing frame, an unreadable image) raises a
subclass of :class:`UsdiblError`; the CLI turns it into one line and exit code 2. Any other
exception is a bug.
"""
from __future__ import annotations

__all__ = ["UsdiblError", "CaptureError", "FrameError", "ColourError", "StageError", "VolumeError", "GeometryError",
           "SettingsError", "OutputError"]


class UsdiblError(Exception):
    """Base of all errors caused by input rather than by a bug."""


class CaptureError(UsdiblError):
    """A capture manifest is missing, malformed or inconsistent (names file and field)."""


class FrameError(UsdiblError):
    """An image could not be read or does not fit the capture (names the file)."""


class ColourError(UsdiblError):
    """A colour space is unknown to OpenColorIO's built-in config."""


class StageError(UsdiblError):
    """A USD stage or layer cannot be written or does not validate."""


class VolumeError(UsdiblError):
    """A focal volume cannot be built or read (bad rays, grid too large, unreadable .vdb)."""


class GeometryError(UsdiblError):
    """Geometry cannot be made or read: no points, broken user meshes, degenerate faces.

    The message names the file (capture or USD layer), the prim and the problem.
    """


class SettingsError(UsdiblError, ValueError):
    """A stage's settings (flags or keyword arguments) are out of range or inconsistent.

    Names the setting (as its flag where there is one), the value and the allowed range. Also a
    ``ValueError``, so callers of the Python API may catch either.
    """


class OutputError(UsdiblError):
    """An output folder or file cannot be used: it holds or lies inside an input, another
    stage's output, a file where a folder is needed, is read-only, or is locked by a live run.

    Names the path and the problem; nothing of the user's is changed when it is raised.
    """
