"""The episode state machine: observe → simplify → retrieve → (solve → execute)* → score →
summarize → verify → learn. Every step is a request over the bus with its own timeout;
a dead instance is replaced through failover; any failure ends the episode with a typed
outcome instead of an exception.
"""

from __future__ import annotations

import logging
import time
from collections import defaultdict
from typing import Any, Literal, TypeVar

import msgspec
from triplebus.policy.api import builtin_api_defs
from triplebus.policy.learned import check_learned_api, check_learned_demo
from triplebus.policy.scoring import goal_from_state, state_error
from triplebus.runtime import (
    Bus,
    NodeConfig,
    RemoteError,
    RequestError,
    RequestTimeout,
    TriplebusError,
)
from triplebus.schemas import (
    ApiDef,
    CritiqueRequest,
    CritiqueResult,
    EpisodeResult,
    ExecuteRequest,
    ExecuteResult,
    LibraryAppend,
    LibraryUpdate,
    LLMUsage,
    Message,
    PerceiveRequest,
    ResetRequest,
    RetrieveRequest,
    RetrieveResult,
    SceneObservation,
    SimplifyRequest,
    SimplifyResult,
    SkillProposal,
    SkillVerdict,
    SolveRequest,
    SolveResult,
    SummarizeRequest,
    TaskSubmission,
    WorldState,
    topics,
)

__all__ = ["METHODS", "Method", "StageTimeouts", "Supervisor", "SupervisorConfig"]

log = logging.getLogger("triplebus.supervisor")


class Method(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Which stages a pipeline runs (the method and its ablations)."""

    simplify: bool = True
    retrieve: bool = True
    feedback: bool = True
    summarize: bool = True
    solver_prompt: str = ""  # "" = the solver's configured prompt version
    # One line for reports: which published system the configuration stands for.
    description: str = ""


METHODS: dict[str, Method] = {
    "triple-s": Method(description="Triple-S: simplify, retrieve, solve with feedback, summarize"),
    "no-simplifier": Method(simplify=False),
    "no-summarizer": Method(summarize=False),
    "no-feedback": Method(feedback=False),
    # Baselines of the paper as pipeline configurations. The solver prompt is selected by
    # version (`prompts/solver.<version>.md`); a benchmark deployment sets it per method.
    "cfr": Method(
        simplify=False,
        retrieve=False,
        feedback=False,
        summarize=False,
        solver_prompt="cfr",
        description="CFR-style: one solver call with chain-of-thought, one attempt",
    ),
    "fltrnn": Method(
        retrieve=False,
        feedback=False,
        summarize=False,
        solver_prompt="fltrnn",
        description="FLTRNN-style: decomposition, then a rule-guided solver prompt",
    ),
    "voyager": Method(
        simplify=False,
        solver_prompt="voyager",
        description="VOYAGER-style: skill library, iterative prompting with "
        "execution feedback, new skills summarized",
    ),
}


class StageTimeouts(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Seconds per request of each stage.

    In perception mode the one request to perception waits `observe + perceive`: `observe`
    bounds the render perception asks a sim worker for, `perceive` the perceiving.
    """

    observe: float = 30.0
    perceive: float = 30.0
    simplify: float = 120.0
    retrieve: float = 30.0
    solve: float = 180.0
    execute: float = 120.0
    summarize: float = 120.0
    critic: float = 120.0
    learn: float = 30.0


class SupervisorConfig(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Config of a supervisor process.

    Attributes:
        concurrency: episodes run in parallel.
        max_attempts: solver attempts per episode when execution fails (feedback loop).
        k: demonstrations retrieved per minimal task.
        metric: the success metric (published L1 or the paper's Eq. 4 L2).
        success_eps: success threshold of the error.
        perception: take the scene from the perception service instead of ground truth
            (a submission can also ask for it).
        learn: run the Summary stage after a successful episode.
        learn_unscored: also learn from episodes without a known goal that executed
            cleanly (the verification still has to reproduce their final state).
        critic: ask the summarizer's critic prompt before accepting a skill.
        reproduce_eps: how close re-execution of a proposed skill must land to the
            original final state (same metric).
        failover: other instances tried when the asked one dies or drains.
        delete_similar: a learned demonstration replaces the library's demonstrations more
            similar than its threshold (the paper's append + delete); false: append only.
    """

    node: NodeConfig = msgspec.field(default_factory=lambda: NodeConfig(role="supervisor"))
    concurrency: int = 2
    max_attempts: int = 3
    k: int = 3
    metric: Literal["l1", "l2"] = "l1"
    success_eps: float = 0.05
    perception: bool = False
    learn: bool = True
    learn_unscored: bool = True
    critic: bool = False
    reproduce_eps: float = 0.05
    failover: int = 2
    delete_similar: bool = True
    timeouts: StageTimeouts = msgspec.field(default_factory=StageTimeouts)


R = TypeVar("R", bound=Message)


class _Abort(Exception):
    """Ends an episode early with an outcome (internal control flow)."""

    def __init__(self, outcome: str, error: str) -> None:
        super().__init__(error)
        self.outcome, self.error = outcome, error


class _Episode:
    """Mutable bookkeeping of one running episode."""

    def __init__(self, sub: TaskSubmission, episode_id: str) -> None:
        self.sub = sub
        self.id = episode_id
        self.start = time.monotonic()
        self.stages: dict[str, float] = defaultdict(float)
        self.llm: dict[str, LLMUsage] = {}  # model calls per stage, from the role results
        self.last: Message = sub
        self.models: dict[str, str] = {}
        self.tasks: list[str] = []
        self.unresolved: list[str] = []
        self.cannot = ""
        self.code = ""
        self.attempts = 0
        self.exe: ExecuteResult | None = None
        self.learned: list[str] = []
        self.library_version = 0

    def left(self) -> float:
        return self.sub.timeout_s - (time.monotonic() - self.start)


class Supervisor:
    """Owns episodes. `handle(TaskSubmission) -> EpisodeResult` is the pure handler."""

    def __init__(self, bus: Bus, cfg: SupervisorConfig) -> None:
        self.bus, self.cfg = bus, cfg
        self._builtin = [a.name for a in builtin_api_defs(include_encapsulated=False)]

    # --- bookkeeping ---------------------------------------------------------------------

    def _ask(
        self,
        ep: _Episode,
        stage: str,
        role: str,
        msg: Message,
        timeout: float,
        expect: type[R],
        instance: str | None = None,
    ) -> R:
        """One stage request, timed, bounded by the episode's remaining time; a reply of
        another type than `expect` ends the episode as an error (it is still reported). The
        model calls a role result reports are added to the stage's `ep.llm`."""
        left = ep.left()
        if left <= 0:
            raise _Abort("timeout", f"episode exceeded {ep.sub.timeout_s} s before {stage}")
        t0 = time.monotonic()
        try:
            reply = self.bus.request(
                role, msg, timeout=min(timeout, left), instance=instance, failover=self.cfg.failover
            )
        except RequestError as exc:
            if isinstance(exc, RemoteError) and exc.llm_usage is not None:
                # A role that gave up after calling its model: those calls are the stage's too.
                ep.llm[stage] = ep.llm.get(stage, LLMUsage()) + exc.llm_usage
            # A stage that timed out further on (perception waiting for its render) too.
            late = isinstance(exc, RemoteError) and exc.error_kind == "RequestTimeout"
            outcome = "timeout" if isinstance(exc, RequestTimeout) or late else "error"
            raise _Abort(outcome, f"{stage}: {exc}") from exc
        finally:
            ep.stages[stage] += time.monotonic() - t0
        ep.last = reply
        if not isinstance(reply, expect):
            raise _Abort(
                "error",
                f"{stage}: {role} answered {type(reply).__name__} to {type(msg).__name__}; "
                f"expected {expect.__name__} (a {role} of another version?)",
            )
        usage = _llm_usage(reply)
        if usage is not None:
            ep.llm[stage] = ep.llm.get(stage, LLMUsage()) + usage
        return reply

    def _h(self, ep: _Episode) -> Any:
        return self.bus.header(parent=ep.last, episode_id=ep.id)

    # --- the episode ---------------------------------------------------------------------

    def handle(self, sub: TaskSubmission) -> EpisodeResult:
        ep = _Episode(sub, sub.header.episode_id or sub.header.msg_id)
        method = METHODS.get(sub.method)
        outcome, error, sc, sc2 = "error", "", None, None
        try:
            if method is None:
                raise _Abort("error", f"unknown method {sub.method!r}; known: {sorted(METHODS)}")
            scene = self._observe(ep)
            ep.tasks = self._simplify(ep, scene) if method.simplify else [sub.instruction]
            demos, apis = self._retrieve(ep) if method.retrieve else ([], [])
            self._solve_and_execute(ep, scene, demos, apis, method)
            outcome, error, sc, sc2 = self._judge(ep)
            if method.summarize and sub.learn and self.cfg.learn and self._may_learn(ep, outcome):
                self._learn(ep, apis)
        except _Abort as stop:
            outcome, error = stop.outcome, stop.error
        except TriplebusError as exc:  # a typed failure anywhere ends the episode, not the process
            outcome, error = "error", f"{type(exc).__name__}: {exc}"
        ep.stages["total"] = time.monotonic() - ep.start
        exe = ep.exe
        result = EpisodeResult(
            header=self._h(ep),
            task_id=sub.task_id,
            instruction=sub.instruction,
            outcome=outcome,  # type: ignore[arg-type]
            score=sc,
            score_l2=sc2,
            tasks=ep.tasks,
            unresolved=ep.unresolved,
            code=ep.code,
            attempts=ep.attempts,
            executed_ok=bool(exe and exe.ok),
            error=error,
            final_state=exe.final_state if exe else None,
            stage_latency_s=dict(ep.stages),
            llm_latency_s=sum(u.latency_s for u in ep.llm.values()),
            library_version=ep.library_version,
            learned=ep.learned,
            models=ep.models,
            llm_usage=ep.llm,
        )
        return result  # the reply to the submission: the one copy on the bus

    def _observe(self, ep: _Episode) -> SceneObservation:
        """The scene as it is before the policy runs: a sim worker resets it (every execution
        starts from a reset too) and reports ground truth, or perception has a sim worker
        reset and render it and perceives the frame (which so crosses the bus once, sim to
        perception; the "perceive" stage holds both)."""
        sub, t = ep.sub, self.cfg.timeouts
        if sub.perception or self.cfg.perception:
            obs = self._ask(
                ep,
                "perceive",
                "perception",
                PerceiveRequest(
                    header=self._h(ep),
                    scene=sub.scene,
                    layout_seed=sub.layout_seed,
                    render_timeout_s=min(t.observe, ep.left()),
                ),
                t.observe + t.perceive,
                SceneObservation,
            )
        else:
            obs = self._ask(
                ep,
                "observe",
                "sim",
                ResetRequest(header=self._h(ep), scene=sub.scene, layout_seed=sub.layout_seed),
                t.observe,
                SceneObservation,
            )
        return obs

    def _simplify(self, ep: _Episode, scene: SceneObservation) -> list[str]:
        req = SimplifyRequest(header=self._h(ep), instruction=ep.sub.instruction, scene=scene)
        res = self._ask(
            ep, "simplify", "simplifier", req, self.cfg.timeouts.simplify, SimplifyResult
        )
        ep.models["simplifier"] = res.model
        # What could not be resolved travels beside the tasks, typed: the solver's prompt shows
        # it, so the code can report it rather than guess.
        ep.unresolved, ep.cannot = list(res.unresolved), res.cannot
        return list(res.tasks)

    def _retrieve(self, ep: _Episode) -> tuple[list[Any], list[ApiDef]]:
        # A simplifier that found nothing doable gives no tasks: the request itself is the query.
        queries = ep.tasks or [ep.sub.instruction]
        req = RetrieveRequest(header=self._h(ep), queries=queries, k=self.cfg.k)
        res = self._ask(ep, "retrieve", "library", req, self.cfg.timeouts.retrieve, RetrieveResult)
        ep.library_version = res.library_version
        # (A library of an earlier version also listed the built-in APIs.)
        return list(res.demos), [a for a in res.apis if not a.builtin]

    def _solve_and_execute(
        self,
        ep: _Episode,
        scene: SceneObservation,
        demos: list[Any],
        apis: list[ApiDef],
        method: Method,
    ) -> None:
        t = self.cfg.timeouts
        attempts = self.cfg.max_attempts if method.feedback else 1
        previous, feedback = "", ""
        for attempt in range(1, attempts + 1):
            ep.attempts = attempt
            req = SolveRequest(
                header=self._h(ep),
                instruction=ep.sub.instruction,
                tasks=ep.tasks,
                scene=scene,
                demos=demos,
                apis=apis,
                attempt=attempt,
                previous_code=previous,
                feedback=feedback,
                prompt_version=method.solver_prompt,
                unresolved=ep.unresolved,
                cannot=ep.cannot,
            )
            sol = self._ask(ep, "solve", "solver", req, t.solve, SolveResult)
            ep.models["solver"] = sol.model
            ep.code = sol.code
            exe = self._ask(
                ep,
                "execute",
                "sim",
                ExecuteRequest(
                    header=self._h(ep),
                    code=sol.code,
                    scene=ep.sub.scene,
                    apis=apis,
                    layout_seed=ep.sub.layout_seed,
                    timeout_s=t.execute,
                ),
                t.execute + 10,
                ExecuteResult,
            )
            ep.exe = exe
            ep.stages["sim_policy"] += exe.wall_time_s  # the policy itself, inside "execute"
            if exe.ok:
                return
            line = f" at line {exe.error_line}" if exe.error_line else ""
            previous, feedback = sol.code, f"{exe.error_kind}{line}: {exe.error_message}"

    def _judge(self, ep: _Episode) -> tuple[str, str, float | None, float | None]:
        exe, goal = ep.exe, ep.sub.goal
        if exe is None:
            return "error", "nothing was executed", None, None
        if not exe.ok:
            line = f" (line {exe.error_line})" if exe.error_line else ""
            return "error", f"{exe.error_kind}{line}: {exe.error_message}", None, None
        if goal is None or exe.final_state is None:
            return ("cannot" if exe.said and not _moved(exe) else "executed"), "", None, None
        try:
            sc = state_error(exe.final_state, goal, norm="l1")
            sc2 = state_error(exe.final_state, goal, norm="l2")
        except ValueError as exc:
            return "error", f"scoring: {exc}", None, None
        main = sc if self.cfg.metric == "l1" else sc2
        return ("success" if main < self.cfg.success_eps else "failure"), "", sc, sc2

    def _may_learn(self, ep: _Episode, outcome: str) -> bool:
        return outcome == "success" or (outcome == "executed" and self.cfg.learn_unscored)

    # --- the Summary stage ---------------------------------------------------------------

    def _learn(self, ep: _Episode, apis: list[ApiDef]) -> None:
        t = self.cfg.timeouts
        try:
            prop = self._ask(
                ep,
                "summarize",
                "summarizer",
                SummarizeRequest(
                    header=self._h(ep),
                    instruction=ep.sub.instruction,
                    tasks=ep.tasks,
                    code=ep.code,
                    apis=apis,
                ),
                t.summarize,
                SkillProposal,
            )
        except _Abort as exc:  # learning is best effort: the episode's outcome stands
            log.warning("summary stage failed: %s", exc.error)
            return
        ep.models["summarizer"] = prop.model
        if prop.api is None or prop.demo is None:
            return
        verdict = self._verify(ep, prop, apis)
        self.bus.publish(topics.skill_verdict(self.bus.ns), verdict)
        if not verdict.accepted:
            return
        try:
            upd = self._ask(
                ep,
                "learn",
                "library",
                LibraryAppend(
                    header=self._h(ep),
                    api=prop.api,
                    demo=prop.demo,
                    delete_similar=self.cfg.delete_similar,
                ),
                t.learn,
                LibraryUpdate,
            )
        except _Abort as exc:
            log.warning("library refused the skill: %s", exc.error)
            return
        ep.library_version = upd.version
        ep.learned = [prop.api.name]

    def _verify(self, ep: _Episode, prop: SkillProposal, apis: list[ApiDef]) -> SkillVerdict:
        """Static check, re-execution reproducing the original final state, optional critic."""
        if prop.api is None or prop.demo is None:  # _learn only verifies complete proposals
            raise ValueError("a skill proposal without an API or a demonstration")
        api, demo = prop.api, prop.demo
        checks: dict[str, bool] = {}
        reasons: list[str] = []
        known = [*self._builtin, *(a.name for a in apis)]
        new_name = api.name not in known
        checks["new_name"] = new_name
        if not new_name:
            reasons.append(f"an API named {api.name!r} exists already")
        learned = [a.name for a in apis]
        # The library checks a proposal with the same function before it appends it.
        v_api = check_learned_api(api.name, api.source, self._builtin, learned).problems
        v_demo = check_learned_demo(demo.code, [*known, api.name], [*learned, api.name]).problems
        checks["static"] = not v_api and not v_demo
        reasons += [f"api {v}" for v in v_api] + [f"demo {v}" for v in v_demo]
        checks["uses_api"] = f"{api.name}(" in demo.code
        if not checks["uses_api"]:
            reasons.append(f"the demonstration does not call {api.name}")
        original = ep.exe.final_state if ep.exe else None
        if all(checks.values()) and original is not None:
            checks["reproduces"] = self._reproduces(ep, demo.code, [*apis, api], original, reasons)
        if all(checks.values()) and self.cfg.critic:
            try:
                res = self._ask(
                    ep,
                    "verify",
                    "summarizer",
                    CritiqueRequest(header=self._h(ep), proposal=prop, original_code=ep.code),
                    self.cfg.timeouts.critic,
                    CritiqueResult,
                )
            except _Abort as exc:  # no verdict from the critic: the skill is not accepted
                checks["critic"] = False
                reasons.append(f"critic: {exc.error}")
            else:
                checks["critic"] = res.accept
                if not res.accept:
                    reasons.append(f"critic: {res.reason}")
        accepted = bool(checks) and all(checks.values()) and "reproduces" in checks
        return SkillVerdict(
            header=self._h(ep),
            proposal_id=prop.header.msg_id,
            accepted=accepted,
            checks=checks,
            reasons=reasons,
        )

    def _reproduces(
        self, ep: _Episode, code: str, apis: list[ApiDef], original: WorldState, reasons: list[str]
    ) -> bool:
        try:
            res = self._ask(
                ep,
                "verify",
                "sim",
                ExecuteRequest(
                    header=self._h(ep),
                    code=code,
                    scene=ep.sub.scene,
                    apis=apis,
                    layout_seed=ep.sub.layout_seed,
                ),
                self.cfg.timeouts.execute,
                ExecuteResult,
            )
        except _Abort as exc:
            reasons.append(f"re-execution: {exc.error}")
            return False
        if not res.ok or res.final_state is None:
            reasons.append(f"re-execution failed: {res.error_kind}: {res.error_message}")
            return False
        blocks = [n for n in original.objects if not n.endswith("_mug")]
        err = state_error(res.final_state, goal_from_state(original, blocks), norm=self.cfg.metric)
        if err >= self.cfg.reproduce_eps:
            reasons.append(f"re-execution lands {err:.3f} from the original final state")
            return False
        return True


def _llm_usage(reply: Message) -> LLMUsage | None:
    """The model calls behind a role result (None for replies of services, or of a role of a
    version that did not report them)."""
    match reply:
        case SimplifyResult() | SolveResult() | SkillProposal() | CritiqueResult():
            return reply.llm_usage
    return None


def _moved(exe: ExecuteResult) -> bool:
    quiet = {"say", "get_obj_pose", "get_current_pose", "get_obj_mass"}
    return any(c.split("(")[0].removeprefix("pri.") not in quiet for c in exe.api_calls)
