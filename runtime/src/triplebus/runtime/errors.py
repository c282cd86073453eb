"""The triplebus exception tree.

    TriplebusError                 base of everything triplebus raises on purpose
    ├── ConfigError                a config file or override is invalid ($.path in the message)
    ├── BusError                   Zenoh session could not be opened or used
    ├── DecodeError                a payload is not a valid message of its topic's type
    ├── RequestError               request/reply failures
    │   ├── RequestTimeout         no reply within the deadline
    │   ├── NoPeer                 no live instance of the role to ask
    │   ├── PeerLost               the instance asked died before replying
    │   └── RemoteError            the instance replied with an RpcError
    │       └── Busy               its request queue was full: retry later
    └── (subsystems add their own subclasses: LLM, sim, library, recorder errors)

Each error says what was expected, what arrived, and what to do next.
"""

from __future__ import annotations

from triplebus.schemas import LLMUsage
from triplebus.schemas.errors import TriplebusError

__all__ = [
    "BusError",
    "Busy",
    "ConfigError",
    "DecodeError",
    "NoPeer",
    "PeerLost",
    "RemoteError",
    "RequestError",
    "RequestTimeout",
    "SchemaMismatch",
    "TriplebusError",
]


class ConfigError(TriplebusError):
    """A configuration is invalid; the message names the offending `$.path`."""


class BusError(TriplebusError):
    """The Zenoh session could not be opened or an operation on it failed."""


class DecodeError(TriplebusError):
    """A payload did not decode as its topic's message type."""

    def __init__(self, key: str, expected: str, detail: str, size: int) -> None:
        super().__init__(
            f"payload of {size} B on {key!r} is not a valid {expected}: {detail}. "
            "The message was dropped; check the sender's schema version."
        )
        self.key = key
        self.expected = expected
        self.detail = detail
        self.size = size


class RequestError(TriplebusError):
    """A request over the bus did not get a usable reply."""


class RequestTimeout(RequestError):
    def __init__(self, role: str, instance: str, request_type: str, timeout: float) -> None:
        super().__init__(
            f"no reply from {role}/{instance} to {request_type} within {timeout:.3g} s; "
            "the instance may be overloaded or stuck: retry, raise the timeout, or start another"
        )
        self.role, self.instance, self.request_type, self.timeout = (
            role,
            instance,
            request_type,
            timeout,
        )


class NoPeer(RequestError):
    def __init__(self, role: str, waited: float) -> None:
        super().__init__(
            f"no live instance of role {role!r} (waited {waited:.3g} s); "
            f"start one (`triplebus-{role} --config ...`) or check the bus endpoints"
        )
        self.role, self.waited = role, waited


class PeerLost(RequestError):
    def __init__(self, role: str, instance: str, request_type: str) -> None:
        super().__init__(
            f"{role}/{instance} left the bus before replying to {request_type}; "
            "the request can be sent to another instance"
        )
        self.role, self.instance, self.request_type = role, instance, request_type


class RemoteError(RequestError):
    """`llm_usage`: the model calls the instance made before it gave up (from its reply)."""

    def __init__(
        self,
        role: str,
        instance: str,
        error_kind: str,
        message: str,
        retryable: bool,
        llm_usage: LLMUsage | None = None,
    ):
        super().__init__(f"{role}/{instance} answered {error_kind}: {message}")
        self.role, self.instance = role, instance
        self.error_kind, self.remote_message, self.retryable = error_kind, message, retryable
        self.llm_usage = llm_usage


class SchemaMismatch(RemoteError):
    """The request or its reply did not decode as the message type its key carries: the two
    processes run different schema versions. Not retryable: sent again, it fails again.

    Raised when the serving instance says it could not decode the request, or when its reply
    does not decode here; either way at once, instead of a timeout.
    """

    def __init__(self, role: str, instance: str, message: str) -> None:
        super().__init__(role, instance, "SchemaMismatch", message, False)


class Busy(RemoteError):
    """The instance's request queue was full, so the request was refused unhandled.

    Retryable: nothing ran, so the same request can be sent again later (or elsewhere).
    """

    def __init__(self, role: str, instance: str, message: str) -> None:
        super().__init__(role, instance, "Busy", message, True)
