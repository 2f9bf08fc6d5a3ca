"""The one error type the control room raises for bad parameters or failed designs."""

from __future__ import annotations


class ControlDesignError(ValueError):
    """A controller cannot be designed or built from the given parameters (one-line message)."""
