"""The analysis subpackage's one error class."""

from __future__ import annotations

__all__ = ['AnalysisError']


class AnalysisError(ValueError):
    """A flight log that cannot be analysed: missing or malformed file, a topic, signal or field
    it lacks, data too short; the message names the file (and line or topic) and the problem."""
