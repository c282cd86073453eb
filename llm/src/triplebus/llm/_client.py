"""`LLMClient`: the one object a role talks to a model through.

It times every call, hands an `ExchangeRecord` (all of an `LLMExchange` but the header) to
the role's `on_exchange` callback for success and failure alike, and hot-swaps backends:
a call runs to its end on the backend it started on, later calls use the new one, and a
replaced backend is closed once its last in-flight call has returned.

Typical use in a role::

    def publish(rec: ExchangeRecord) -> None:
        bus.publish(topics.llm(ns, "solver"), rec.to_message(bus.header(parent=rec.request)))

    client = LLMClient(cfg.model, role="solver", on_exchange=publish, secrets=cfg.secrets)
    reply = client.ask(PROMPT, solve_request)  # render + complete + publish
    answer = parse_answer(reply.text)          # the solver's PROMPT and parser
"""

from __future__ import annotations

import functools
import threading
import time
from collections.abc import Callable
from types import TracebackType
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, runtime_checkable

import msgspec
from triplebus.llm._errors import (
    LLMConfigError,
    LLMError,
    LLMMalformedResponse,
    LLMTruncated,
)
from triplebus.llm._factory import make_backend
from triplebus.llm._secrets import LLMSecrets
from triplebus.llm._types import LLMBackend, LLMCall, LLMReply
from triplebus.schemas import ChatMessage, Header, LLMExchange, LLMUsage, Message, ModelConfig

if TYPE_CHECKING:
    from triplebus.llm.prompting import RolePrompt

__all__ = ["BackendFactory", "ExchangeRecord", "ExchangeSink", "LLMClient", "SwapResult"]

R = TypeVar("R", bound=Message)


class ExchangeRecord(msgspec.Struct, frozen=True, kw_only=True):
    """One finished LLM call: every `LLMExchange` field except the header.

    `request` is the message the call answered (the natural `parent` of the header); it is
    not part of the exchange itself.
    """

    role: str
    backend: str
    model: str
    messages: list[ChatMessage]
    params: dict[str, Any] = {}
    response: str = ""
    error: str = ""
    latency_s: float = 0.0
    prompt_tokens: int = 0
    completion_tokens: int = 0
    prompt_version: str = ""
    request: Message | None = None

    def fields(self) -> dict[str, Any]:
        """Keyword arguments for `LLMExchange(header=..., **fields)`."""
        return {f: getattr(self, f) for f in self.__struct_fields__ if f != "request"}

    def to_message(self, header: Header) -> LLMExchange:
        """The wire message, with a header built by the caller's bus."""
        return LLMExchange(header=header, **self.fields())


ExchangeSink = Callable[[ExchangeRecord], None]
"""Receives every finished call (success or failure); typically builds a header and publishes."""

BackendFactory = Callable[[ModelConfig], LLMBackend]
"""Builds a backend for a config (default: `make_backend` with the client's secrets)."""


class SwapResult(msgspec.Struct, frozen=True, kw_only=True):
    """What a hot swap did: the configs before and after, and calls still on the old one."""

    previous: ModelConfig
    current: ModelConfig
    in_flight_on_previous: int


@runtime_checkable
class _Closable(Protocol):
    def close(self) -> None: ...


class _Slot:
    """A backend and the number of calls running on it."""

    def __init__(self, cfg: ModelConfig, backend: LLMBackend) -> None:
        self.cfg = cfg
        self.backend = backend
        self.in_flight = 0
        self.retired = False


class LLMClient:
    """Thread-safe, hot-swappable access to a role's model.

    Args:
        cfg: the initial model config.
        role: the role name recorded on exchanges when a call does not say otherwise.
        on_exchange: called once per call, after it finished, with its `ExchangeRecord`.
            Called on the calling thread; an exception it raises propagates to the caller.
        secrets: API-key source for backends that need one.
        factory: builds backends; defaults to `make_backend(cfg, secrets=secrets)`.
        prompt_version: label recorded on exchanges of `complete` calls that give none.

    Raises:
        LLMConfigError: the initial backend cannot be built.
    """

    def __init__(
        self,
        cfg: ModelConfig,
        *,
        role: str = "",
        on_exchange: ExchangeSink | None = None,
        secrets: LLMSecrets | None = None,
        factory: BackendFactory | None = None,
        prompt_version: str = "",
    ) -> None:
        self.role = role
        self._on_exchange = on_exchange
        self._secrets = secrets
        self._factory: BackendFactory = factory or self._default_factory
        self._prompt_version = prompt_version
        self._lock = threading.Lock()
        self._slot = _Slot(cfg, self._factory(cfg))
        self._closed = False

    def _default_factory(self, cfg: ModelConfig) -> LLMBackend:
        return make_backend(cfg, secrets=self._secrets)

    @property
    def config(self) -> ModelConfig:
        """The config later calls will use."""
        with self._lock:
            return self._slot.cfg

    @property
    def backend(self) -> LLMBackend:
        """The backend later calls will use."""
        with self._lock:
            return self._slot.backend

    @property
    def in_flight(self) -> int:
        """Calls running on the current backend."""
        with self._lock:
            return self._slot.in_flight

    def complete(self, call: LLMCall, *, prompt_version: str | None = None) -> LLMReply:
        """Run `call` on the current backend, report it to `on_exchange`, return the reply
        (its `latency_s` the wall time measured here, as in the exchange).

        Raises:
            LLMConfigError: the client was closed.
            LLMError: whatever the backend raised (after the failure was reported).
        """
        with self._lock:
            if self._closed:
                raise LLMConfigError(
                    f"LLM client of role {self.role or call.role!r} is closed",
                    expected="an open client",
                    got="a call after close()",
                    hint="Build a new LLMClient; a closed one has released its backend.",
                )
            slot = self._slot
            slot.in_flight += 1
        pv = self._prompt_version if prompt_version is None else prompt_version
        t0 = time.monotonic()
        try:
            reply = slot.backend.complete(call)
        except Exception as e:
            latency = time.monotonic() - t0
            self._release(slot)
            # Report the failure too: a log must show failed calls to replay them faithfully.
            self._report(
                call,
                slot,
                pv,
                latency,
                response=e.raw if isinstance(e, LLMMalformedResponse) else "",
                error=f"{type(e).__name__}: {e}",
                tokens=(e.prompt_tokens, e.completion_tokens)
                if isinstance(e, LLMTruncated)
                else (0, 0),
            )
            raise
        latency = time.monotonic() - t0
        self._release(slot)
        if reply.latency_s != latency:  # the caller sees the time its exchange records
            reply = msgspec.structs.replace(reply, latency_s=latency)
        self._report(call, slot, pv, latency, reply=reply)
        return reply

    def ask(
        self,
        prompt: RolePrompt[R],
        request: R,
        *,
        version: str = "v1",
        params: dict[str, Any] | None = None,
    ) -> LLMReply:
        """Render `prompt` for `request`, run it, and return the reply.

        Args:
            prompt: the role's prompt (each role package has one, e.g. the solver's `PROMPT`).
            request: the typed request that prompt renders.
            version: prompt template version.
            params: per-call backend parameters (e.g. {"temperature": 0.7}).

        When the config knows the model's context window (`context_tokens`), the request is
        shrunk by the prompt's `shrink` until prompt and answer fit. An answer cut off at its
        token budget is asked for once more with twice the budget; the reply's usage then
        covers both calls. An error carries what the request cost in its `usage`, so a role
        that asks again can count it.

        Raises:
            LLMConfigError: no template for this version, a request of another type, or a
                prompt that cannot be made to fit the context window.
            LLMError: the backend failed.
        """
        label = prompt.version_label(version)
        cfg = self.config
        budget = int((params or {}).get("max_tokens", cfg.max_tokens))
        fit = functools.partial(
            prompt.fitted_call, request, context_tokens=cfg.context_tokens, version=version
        )
        first_call = fit(max_tokens=budget, params=params)  # nothing is spent if this fails
        t0 = time.monotonic()
        try:
            return self.complete(first_call, prompt_version=label)
        except LLMTruncated as cut:
            # Asked again even when it was looping: in the Qwen runs two of three answers the
            # check called looping were completed by the retry.
            first = cut
            _charged(cut, t0, calls=1)
            budget = cut.max_tokens or budget
        except LLMError as e:
            _charged(e, t0, calls=1)
            raise
        # Cut off at its budget: ask once more with twice the budget (the first attempt is on
        # the record as a failed exchange), the request shrunk further if the window needs it.
        # A second cut-off reaches the role.
        bigger = {**(params or {}), "max_tokens": 2 * budget}
        try:
            retry = fit(max_tokens=2 * budget, params=bigger)
        except LLMConfigError:
            raise first from None  # no room for a longer answer: the cut-off is the news
        try:
            reply = self.complete(retry, prompt_version=label)
        except LLMError as e:
            _charged(e, t0, calls=2, earlier=first)
            raise
        return msgspec.structs.replace(
            reply,
            latency_s=time.monotonic() - t0,
            calls=reply.calls + 1,
            prompt_tokens=reply.prompt_tokens + first.prompt_tokens,
            completion_tokens=reply.completion_tokens + first.completion_tokens,
        )

    def swap(self, cfg: ModelConfig) -> ModelConfig:
        """Switch to a backend for `cfg`; return the previous config.

        The new backend is built first: if that fails, nothing changes. Calls already
        running finish on the old backend, which is closed after the last one.

        Raises:
            LLMConfigError: the new backend cannot be built.
        """
        return self.swap_detailed(cfg).previous

    def swap_detailed(self, cfg: ModelConfig) -> SwapResult:
        """Like `swap`, also saying how many calls were still running on the old backend."""
        backend = self._factory(cfg)
        new = _Slot(cfg, backend)
        with self._lock:
            closed = self._closed
            if not closed:
                old, self._slot = self._slot, new
                old.retired = True
                n = old.in_flight
        if closed:
            _close(backend)
            raise LLMConfigError(
                f"LLM client of role {self.role!r} is closed",
                expected="an open client",
                got=f"a swap to {cfg.backend}/{cfg.model} after close()",
                hint="Build a new LLMClient instead.",
            )
        if n == 0:
            _close(old.backend)
        return SwapResult(previous=old.cfg, current=cfg, in_flight_on_previous=n)

    def close(self) -> None:
        """Close the current backend (idempotent). Running calls finish first."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            slot = self._slot
            slot.retired = True
            n = slot.in_flight
        if n == 0:
            _close(slot.backend)

    def __enter__(self) -> LLMClient:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _release(self, slot: _Slot) -> None:
        with self._lock:
            slot.in_flight -= 1
            done = slot.retired and slot.in_flight == 0
        if done:
            _close(slot.backend)

    def _report(
        self,
        call: LLMCall,
        slot: _Slot,
        pv: str,
        latency: float,
        *,
        reply: LLMReply | None = None,
        response: str = "",
        error: str = "",
        tokens: tuple[int, int] = (0, 0),
    ) -> None:
        if self._on_exchange is None:
            return
        params: dict[str, Any] = {
            "temperature": slot.cfg.temperature,
            "max_tokens": slot.cfg.max_tokens,
        }
        if call.response_schema is not None:
            params["json_schema"] = slot.cfg.json_schema
            if slot.cfg.json_schema and slot.cfg.json_format != "json_schema":
                params["json_format"] = slot.cfg.json_format
        # What shaped the call, when set: a replay of a fitted run needs the same window.
        if slot.cfg.stop:
            params["stop"] = list(slot.cfg.stop)
        if slot.cfg.context_tokens:
            params["context_tokens"] = slot.cfg.context_tokens
        params.update(call.params)
        self._on_exchange(
            ExchangeRecord(
                role=call.role or self.role,
                backend=reply.backend if reply else slot.backend.name,
                model=reply.model if reply else slot.backend.model,
                messages=list(call.messages),
                params=params,
                response=reply.text if reply else response,
                error=error,
                latency_s=latency,
                prompt_tokens=reply.prompt_tokens if reply else tokens[0],
                completion_tokens=reply.completion_tokens if reply else tokens[1],
                prompt_version=pv,
                request=call.request,
            )
        )


def _close(backend: LLMBackend) -> None:
    if isinstance(backend, _Closable):
        backend.close()


def _charged(err: LLMError, t0: float, *, calls: int, earlier: LLMTruncated | None = None) -> None:
    """Set `err.usage` to what the failed request cost since `t0` (tokens as far as the
    server reported them for cut-off answers)."""
    cut_offs = [e for e in (earlier, err) if isinstance(e, LLMTruncated)]
    err.usage = LLMUsage(
        calls=calls,
        latency_s=time.monotonic() - t0,
        prompt_tokens=sum(c.prompt_tokens for c in cut_offs),
        completion_tokens=sum(c.completion_tokens for c in cut_offs),
    )
