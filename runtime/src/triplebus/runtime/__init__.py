"""triplebus runtime: the node loop on Zenoh, typed pub/sub and request/reply, discovery,
config loading, errors, the service shell (`triplebus.runtime.service`), the process
orchestrator (`triplebus.runtime.deployment`) and a `FakeBus` for unit tests.

It knows no LLM: the client and backends are `triplebus.llm`, the policy contract (API table,
static code check) is `triplebus.policy`.
"""

from triplebus.runtime._bus import Bus, Handler, PeerCallback, Subscription
from triplebus.runtime._config import (
    DEFAULT_HUB,
    BusConfig,
    NodeConfig,
    TlsConfig,
    default_instance,
    load_config,
    zenoh_config,
)
from triplebus.runtime._fake import FakeBus, FakeNetwork, key_matches
from triplebus.runtime._node import Node, NodeStats, TypedPublisher, each_sample
from triplebus.runtime._signals import SignalStop, stop_on_signals
from triplebus.runtime.errors import (
    BusError,
    Busy,
    ConfigError,
    DecodeError,
    NoPeer,
    PeerLost,
    RemoteError,
    RequestError,
    RequestTimeout,
    SchemaMismatch,
    TriplebusError,
)

__all__ = [
    "DEFAULT_HUB",
    "Bus",
    "BusConfig",
    "BusError",
    "Busy",
    "ConfigError",
    "DecodeError",
    "FakeBus",
    "FakeNetwork",
    "Handler",
    "NoPeer",
    "Node",
    "NodeConfig",
    "NodeStats",
    "PeerCallback",
    "PeerLost",
    "RemoteError",
    "RequestError",
    "RequestTimeout",
    "SchemaMismatch",
    "SignalStop",
    "Subscription",
    "TlsConfig",
    "TriplebusError",
    "TypedPublisher",
    "default_instance",
    "each_sample",
    "key_matches",
    "load_config",
    "stop_on_signals",
    "zenoh_config",
]
