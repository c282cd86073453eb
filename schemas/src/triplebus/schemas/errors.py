"""The base of every error triplebus raises on purpose.

It lives here, in the package every other one depends on, so that a package below the runtime
(the policy contract) raises errors of the same tree. The tree itself, and its subclasses for
the bus, are in `triplebus.runtime.errors`.
"""

from __future__ import annotations

__all__ = ["TriplebusError"]


class TriplebusError(Exception):
    """Base of every error triplebus raises on purpose."""
