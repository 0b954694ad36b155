"""Exceptions raised by warp-clumps."""

from __future__ import annotations


class GroomError(ValueError):
    """Bad groom data or parameters; the message names the curve, attribute or parameter at fault."""


class GroomFileError(GroomError):
    """A groom file that does not match its format; the message names the byte offset or field at fault."""
