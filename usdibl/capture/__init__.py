"""The capture room: what a user hands usdibl, read defensively.

- :mod:`usdibl.capture.manifest`: the capture manifest (JSON), its limits and validation.
- :mod:`usdibl.capture.frames`: probe frames (loading, the pixel policy, missing frames).
- :mod:`usdibl.capture.colour`: colour spaces (OpenColorIO) and luminance weights.

Image file reading and writing lives in :mod:`usdibl.io.images` (re-exported by ``frames``).
"""
