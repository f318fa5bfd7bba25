"""The error every worker model raises on bad input."""

from __future__ import annotations


class HumanModelError(ValueError):
    """Bad skeleton or clip input; the message names the shape or value."""
