"""Exceptions raised by :mod:`usdibl_samples` for requests a user can fix."""
from __future__ import annotations

__all__ = ["SampleError"]


class SampleError(ValueError):
    """A sample capture cannot be made as asked: a flag out of range, a request too large for
    the machine (the message carries the estimate), an unusable output folder.

    Also a ``ValueError``, which the sample generators raise for bad arguments. The ``usdibl``
    CLI prints it as one line (exit code 2).
    """
