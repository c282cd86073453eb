"""Every key expression of triplebus, built in one place.

Layout (all under ``triplebus/<ns>/``)::

    rpc/<role>/<instance>/req         request union of role   requester -> one instance
                                                              (TaskSubmission: user -> supervisor)
    rpc/<role>/<instance>/rep         reply union of role     instance -> requester
    llm/<role>/<instance>             LLMExchange             every LLM call
    control/<role>                    RoleConfig | Drain      `triplebus swap`
    control/<role>/<instance>/ack     RoleConfigAck
    library/update                    LibraryUpdate | LibraryVersion
    skill/verdict                     SkillVerdict
    event/<role>/<instance>           Event
    status/<role>/<instance>          Status
    alive/<role>/<instance>           (liveliness token, no payload)

Requests and replies are correlated by ``header.msg_id`` / ``header.parent_id``. A task is
submitted as a request to the supervisor; scene observations and camera frames travel only as
replies (``SceneObservation`` from the sim or perception, ``CameraFrame`` from the sim to
whoever asked for the render: perception, in an episode). An episode's result is the
supervisor's reply to its submission (``rpc/supervisor/<instance>/rep``), published once:
``episode/result``, where earlier versions also broadcast it (the same message, so every log
held each result twice), is gone, and is still decoded in old logs. The keys ``task/submit``,
``scene/<instance>`` and ``camera/<instance>`` of earlier versions had no publisher and no
subscriber, so no log holds them, and are gone.
"""

from __future__ import annotations

from typing import Any, Final, NamedTuple

from triplebus.schemas import _messages as m

__all__ = [
    "PREFIX",
    "ROLES",
    "RPC",
    "Topic",
    "alive",
    "alive_pattern",
    "control",
    "control_ack",
    "event",
    "everything",
    "library_update",
    "llm",
    "parse_key",
    "rpc_reply",
    "rpc_reply_pattern",
    "rpc_request",
    "skill_verdict",
    "status",
    "status_pattern",
    "type_for_key",
]

PREFIX: Final = "triplebus"

ROLES: Final = (
    "supervisor",
    "simplifier",
    "solver",
    "summarizer",
    "sim",
    "perception",
    "library",
    "recorder",
    "llm",
    "cli",
)

# role -> (request union, reply union). Every reply union carries RpcError.
RPC: Final[dict[str, tuple[Any, Any]]] = {
    "supervisor": (m.TaskSubmission, m.EpisodeResult | m.RpcError),
    "simplifier": (m.SimplifyRequest, m.SimplifyResult | m.RpcError),
    "solver": (m.SolveRequest, m.SolveResult | m.RpcError),
    "summarizer": (
        m.SummarizeRequest | m.CritiqueRequest,
        m.SkillProposal | m.CritiqueResult | m.RpcError,
    ),
    "sim": (
        m.ExecuteRequest | m.ResetRequest | m.ObserveRequest | m.RenderRequest,
        m.ExecuteResult | m.SceneObservation | m.CameraFrame | m.RpcError,
    ),
    "perception": (m.PerceiveRequest, m.SceneObservation | m.RpcError),
    "library": (
        m.RetrieveRequest | m.LibraryAppend | m.LibraryVersionRequest,
        m.RetrieveResult | m.LibraryUpdate | m.LibraryVersion | m.RpcError,
    ),
    # A model service (`triplebus-llm`): says which model it serves at which endpoint.
    "llm": (m.ModelInfoRequest, m.ModelInfo | m.RpcError),
}


class Topic(NamedTuple):
    """A key expression and the (union) type of every message published on it."""

    key: str
    type: Any


def _k(ns: str, *parts: str) -> str:
    for p in (ns, *parts):
        if not p or "/" in p or p in ("*", "**") or "$" in p or "#" in p or "?" in p:
            raise ValueError(f"invalid key chunk {p!r}: non-empty, no '/', '*', '$', '#', '?'")
    return "/".join((PREFIX, ns, *parts))


def _rpc(role: str) -> tuple[Any, Any]:
    try:
        return RPC[role]
    except KeyError:
        raise ValueError(
            f"role {role!r} serves no requests; roles that do: {sorted(RPC)}"
        ) from None


def rpc_request(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "rpc", role, instance, "req"), _rpc(role)[0])


def rpc_reply(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "rpc", role, instance, "rep"), _rpc(role)[1])


def rpc_reply_pattern(ns: str, role: str) -> Topic:
    """Replies of every instance of `role` (what a requester subscribes to)."""
    return Topic(_k(ns, "rpc", role) + "/*/rep", _rpc(role)[1])


def llm(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "llm", role, instance), m.LLMExchange)


def control(ns: str, role: str) -> Topic:
    return Topic(_k(ns, "control", role), m.RoleConfig | m.Drain)


def control_ack(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "control", role, instance, "ack"), m.RoleConfigAck)


def library_update(ns: str) -> Topic:
    return Topic(_k(ns, "library", "update"), m.LibraryUpdate | m.LibraryVersion)


def skill_verdict(ns: str) -> Topic:
    return Topic(_k(ns, "skill", "verdict"), m.SkillVerdict)


def event(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "event", role, instance), m.Event)


def status(ns: str, role: str, instance: str) -> Topic:
    return Topic(_k(ns, "status", role, instance), m.Status)


def status_pattern(ns: str, role: str) -> Topic:
    """Heartbeats of every instance of `role`."""
    return Topic(_k(ns, "status", role) + "/*", m.Status)


def alive(ns: str, role: str, instance: str) -> str:
    """Liveliness token key of one node."""
    return _k(ns, "alive", role, instance)


def alive_pattern(ns: str, role: str | None = None) -> str:
    """Liveliness tokens of every node (or every instance of `role`)."""
    return _k(ns, "alive", role) + "/*" if role else _k(ns, "alive") + "/*/*"


def everything(ns: str) -> str:
    """Wildcard over all traffic of a namespace (what the recorder subscribes to)."""
    return _k(ns) + "/**"


def parse_key(key: str) -> tuple[str, list[str]]:
    """Split a triplebus key into (namespace, remaining chunks).

    Raises:
        ValueError: the key is not under ``triplebus/<ns>/``.
    """
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX:
        raise ValueError(f"not a triplebus key: {key!r} (expected 'triplebus/<ns>/...')")
    return parts[1], parts[2:]


def type_for_key(key: str) -> Any:
    """The message (union) type published on a concrete key.

    Raises:
        ValueError: the key matches no triplebus topic.
    """
    _, rest = parse_key(key)
    match rest:
        case ["episode", "result"]:  # recorded by earlier versions
            return m.EpisodeResult
        case ["rpc", role, _, "req"] if role in RPC:
            return RPC[role][0]
        case ["rpc", role, _, "rep"] if role in RPC:
            return RPC[role][1]
        case ["llm", _, _]:
            return m.LLMExchange
        case ["control", _]:
            return m.RoleConfig | m.Drain
        case ["control", _, _, "ack"]:
            return m.RoleConfigAck
        case ["library", "update"]:
            return m.LibraryUpdate | m.LibraryVersion
        case ["skill", "verdict"]:
            return m.SkillVerdict
        case ["event", _, _]:
            return m.Event
        case ["status", _, _]:
            return m.Status
    raise ValueError(f"no triplebus topic has the key {key!r}")
