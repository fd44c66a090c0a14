"""The one error of the design package, raised wherever a plant fails a condition a design step needs."""

from __future__ import annotations


class DesignError(ValueError):
    """The plant does not satisfy a condition the design needs; the message says which and why."""
