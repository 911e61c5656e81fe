"""The recording subpackage's one error class."""

from __future__ import annotations

__all__ = ['BagError']


class BagError(RuntimeError):
    """A bag that cannot be written, read or repaired, or a message definition or field that
    cannot be found; the message names the file (or type) and the problem."""
