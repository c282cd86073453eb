"""`LLMRole`: an LLM role's hot-swappable client and control plane on the bus.

A role process (simplifier, solver, summarizer) builds one from its node and its
`LLMRoleConfig`: it owns the `LLMClient`, publishes every call as an `LLMExchange` on
`llm/<role>/<instance>`, resolves a model service named in the config over the bus, and
answers `RoleConfig` (hot swap) and `Drain` control messages.
"""

from __future__ import annotations

import logging
import os
import threading
from collections import OrderedDict
from pathlib import Path

import msgspec
from triplebus.llm._client import ExchangeRecord, LLMClient
from triplebus.llm._errors import LLMConfigError
from triplebus.llm._openai import DEFAULT_BASE_URL
from triplebus.llm._secrets import LLMSecrets, endpoint_listed
from triplebus.runtime import Node, NodeConfig, TriplebusError
from triplebus.schemas import (
    Drain,
    Message,
    ModelConfig,
    ModelInfo,
    ModelInfoRequest,
    RoleConfig,
    RoleConfigAck,
    topics,
)

__all__ = ["LLMRole", "LLMRoleConfig"]

log = logging.getLogger("triplebus.llm.role")


class LLMRoleConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of a role that calls an LLM (simplifier, solver, summarizer).

    Attributes:
        api_key, env_file, api_key_var: where the role's API key comes from (`LLMSecrets`).
        key_endpoints: the base URLs the key is sent to (default: only `model.base_url`, or
            OpenAI's when that is empty). A swap to any other endpoint calls it without the
            key: a message on the bus never decides where a secret goes.
        swap_endpoints: the endpoints a hot swap may point the role at besides those; a swap
            elsewhere, to a model service announcing another endpoint included, is refused
            and acknowledged with the reason. None: any endpoint.
        state_dir: where the instance keeps the model a swap gave it, so that a restart
            resumes on it (`<state_dir>/<ns>/<role>/<instance>.model.json`); "" keeps
            nothing. `triplebus up` and the benchmarks set it inside their run directory.
    """

    node: NodeConfig
    model: ModelConfig = msgspec.field(default_factory=ModelConfig)
    api_key: str = ""
    env_file: str = ""
    api_key_var: str = "OPENAI_API_KEY"
    key_endpoints: list[str] = []
    swap_endpoints: list[str] | None = None
    concurrency: int = 2
    prompt_version: str = "v1"
    state_dir: str = ""


class LLMRole:
    """An LLM role's client and control plane.

    `RoleConfig` on `control/<role>` (for every instance, or this one) swaps the model: calls
    in flight finish on the old backend, later ones use the new one, and a `RoleConfigAck`
    says how many were still running on the old one. `Drain` withdraws the instance.
    """

    def __init__(self, node: Node, cfg: LLMRoleConfig, role: str) -> None:
        self.node = node
        self.role = role
        self._ack_topic = topics.control_ack(node.ns, role, node.instance)
        self._llm_topic = topics.llm(node.ns, role, node.instance)
        self._swap_lock = threading.Lock()
        # Acks of the swaps done, by the RoleConfig's msg_id: `triplebus swap` sends its
        # message again until it is acknowledged (its ack subscription may reach the router
        # after the first copy), and a copy is answered with the same ack, never swapped twice.
        self._acks: OrderedDict[tuple[str, bytes], RoleConfigAck] = OrderedDict()
        self._draining = False
        self._key_endpoints = cfg.key_endpoints or [cfg.model.base_url or DEFAULT_BASE_URL]
        self._swap_endpoints = cfg.swap_endpoints
        self._state = (
            Path(cfg.state_dir).expanduser() / node.ns / role / f"{node.instance}.model.json"
            if cfg.state_dir
            else None
        )
        self.client = LLMClient(
            self._starting_model(cfg.model),
            role=role,
            on_exchange=self._publish_exchange,
            secrets=LLMSecrets(
                api_key=cfg.api_key,
                env_file=cfg.env_file,
                api_key_var=cfg.api_key_var,
                endpoints=self._key_endpoints,
            ),
            prompt_version=cfg.prompt_version,
        )
        node.subscribe(topics.control(node.ns, role), self._on_control)

    def resolve(self, model: ModelConfig) -> ModelConfig:
        """A config that names a model service (`service = "<instance>"`) with that service's
        endpoint and model name, asked over the bus; any other config as it is.

        Waits (bounded by the config's `timeout_s`) for the service to appear: a deployment
        starts the roles and the service together, and the service announces itself only
        once its engine answers.

        Raises:
            LLMConfigError: the service did not appear or answer within `timeout_s`.
        """
        if not model.service:
            return model
        seen = threading.Event()
        self.node.on_peer(
            lambda role, inst, alive: (
                seen.set() if alive and (role, inst) == ("llm", model.service) else None
            )
        )
        try:
            if not seen.wait(model.timeout_s):
                raise TimeoutError(f"no live llm/{model.service} within {model.timeout_s:g} s")
            info = self.node.request(
                "llm",
                ModelInfoRequest(header=self.node.header()),
                timeout=model.timeout_s,
                instance=model.service,
            )
            if not isinstance(info, ModelInfo):
                raise TypeError(f"expected a ModelInfo, got {type(info).__name__}")
        except (TriplebusError, TimeoutError, TypeError) as exc:
            raise LLMConfigError(
                f"model service {model.service!r} of role {self.role}",
                expected=f"a live `triplebus-llm` instance {model.service!r} on ns {self.node.ns}",
                got=str(exc),
                hint="Start it (`triplebus-llm --config deploy/configs/llm-smollm2.toml`), check "
                "`triplebus peers`, or set `base_url` and `model` instead of `service`.",
            ) from exc
        log.info("model service %s: %s at %s", model.service, info.model, info.base_url)
        return msgspec.structs.replace(
            model,
            backend="openai",
            model=info.model,
            base_url=info.base_url,
            context_tokens=model.context_tokens or info.n_ctx,
        )

    def _starting_model(self, configured: ModelConfig) -> ModelConfig:
        """The kept swapped model if it still resolves and is allowed, else the config's:
        a message from the bus must never keep a role from starting."""
        kept = self._swapped_before()
        if kept is not None:
            try:
                return self._allowed(self.resolve(kept))
            except LLMConfigError as exc:
                log.warning("starting on the config's model: the kept one (%s:%s) %s",
                            kept.backend, kept.model, exc)  # fmt: skip
        return self.resolve(configured)

    def _swapped_before(self) -> ModelConfig | None:
        """The model a swap gave this instance before it restarted, if it kept one."""
        if self._state is None or not self._state.is_file():
            return None
        try:
            model = msgspec.json.decode(self._state.read_bytes(), type=ModelConfig)
        except (OSError, msgspec.DecodeError) as exc:
            log.warning("ignoring the swapped model in %s: %s", self._state, exc)
            return None
        log.info("resuming the model a swap gave this instance: %s:%s (from %s)",
                 model.backend, model.model, self._state)  # fmt: skip
        return model

    def _keep(self, model: ModelConfig) -> None:
        if self._state is None:
            return
        try:
            self._state.parent.mkdir(parents=True, exist_ok=True)
            tmp = self._state.with_suffix(".tmp")
            tmp.write_bytes(msgspec.json.encode(model))
            os.replace(tmp, self._state)  # whole or not at all, even if killed meanwhile
        except OSError as exc:
            log.warning("could not keep the swapped model in %s: %s", self._state, exc)

    def _allowed(self, model: ModelConfig) -> ModelConfig:
        """`model` (resolved: a model service's endpoint is the one it announced), unless
        this role's config does not allow its endpoint (`swap_endpoints`; the endpoints the
        key is bound to are always allowed)."""
        if self._swap_endpoints is None or model.backend != "openai":
            return model
        url = model.base_url or DEFAULT_BASE_URL
        allowed = [*self._key_endpoints, *self._swap_endpoints]
        if not endpoint_listed(url, allowed):
            raise LLMConfigError(
                f"swap of role {self.role} to endpoint {url} refused",
                expected=f"one of the endpoints in its config: {', '.join(allowed)}",
                got=url,
                hint="Add it to the role's `swap_endpoints` (its own config file) and restart it.",
            )
        return model

    def _publish_exchange(self, rec: ExchangeRecord) -> None:
        parent = rec.request
        header = (
            self.node.header(parent=parent) if isinstance(parent, Message) else self.node.header()
        )
        self.node.publish(self._llm_topic, rec.to_message(header))

    def _leave_when_idle(self) -> None:
        # Poll, bounded by the node's own stop: in-flight calls may take as long as the LLM.
        while self.node.in_flight() > 0 and not self.node.wait_stopped(0.05):
            pass
        self.node.stop()

    def _on_control(self, msg: Message) -> None:
        match msg:
            case RoleConfig(role=r, instance=inst, model=model) if r == self.role and inst in (
                "",
                self.node.instance,
            ):
                # By id and content, as the reply cache does: a reused id with another
                # model (a CLI's pid reused) is a new swap.
                swap_key = (msg.header.msg_id, msgspec.json.encode(model))
                with self._swap_lock:
                    done = self._acks.get(swap_key)
                    if done is not None:
                        self.node.publish(self._ack_topic, done)
                        return
                    try:
                        result = self.client.swap_detailed(self._allowed(self.resolve(model)))
                    except TriplebusError as exc:
                        self.node.report(
                            "swap_failed",
                            f"swap to {model.backend}:{model.model} failed: {exc}",
                            "error",
                        )
                        current = self.client.config
                        ack = RoleConfigAck(
                            header=self.node.header(parent=msg),
                            role=self.role,
                            instance=self.node.instance,
                            previous=current,
                            current=current,
                            error=f"{type(exc).__name__}: {exc}",
                        )
                    else:
                        ack = RoleConfigAck(
                            header=self.node.header(parent=msg),
                            role=self.role,
                            instance=self.node.instance,
                            previous=result.previous,
                            current=result.current,
                            in_flight_on_previous=result.in_flight_on_previous,
                        )
                        log.info(
                            "swapped model %s -> %s", result.previous.model, result.current.model
                        )
                        self._keep(model)  # as asked: a service is resolved again on restart
                    self._acks[swap_key] = ack
                    while len(self._acks) > 64:
                        self._acks.popitem(last=False)
                self.node.publish(self._ack_topic, ack)
            case Drain(role=r, instance=inst) if r == self.role and inst == self.node.instance:
                with self._swap_lock:
                    if self._draining:
                        return  # a copy (`triplebus drain` sends until the instance leaves)
                    self._draining = True
                log.info("draining: no new requests; in flight: %d", self.node.in_flight())
                self.node.drain()
                threading.Thread(target=self._leave_when_idle, name="drain", daemon=True).start()
            case _:
                pass
