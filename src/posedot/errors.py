"""Typed errors for bad input."""

from __future__ import annotations


class InvalidPose(ValueError):
    """A pose sample, or a whole input, that cannot be estimated.

    ``reason`` is a short machine-readable code (for counters), ``index`` the
    position of the offending sample in the input when there is one, ``t`` its
    timestamp as given.
    """

    def __init__(self, reason: str, message: str, index: int | None = None, t: object = None):
        self.reason = reason
        self.index = index
        self.t = t
        where = "" if index is None else f"sample {index}" + ("" if t is None else f" (t={t})") + ": "
        super().__init__(where + message)
