"""What the library learned, episode by episode and epoch by epoch.

An `EpisodeResult` names the API an episode added to the library (`learned`), not what the
summarizer proposed or why the supervisor's verification refused a proposal. The bench
controller therefore listens on its deployment's bus (`LearningLog`) for

- the summarizer's replies (`SkillProposal`, or an `RpcError` when it failed), and
- the supervisor's `SkillVerdict` (static check, re-execution reproducing the final state,
  the optional critic: `checks`, `reasons`, `accepted`),

both tagged with the episode id, and stores them in the episode's row (`Row.learning`). The
recorder's MCAP log of the run holds the same messages.

`epoch_learning` then says, per method, run and epoch, which APIs were proposed, whether each
was verified, whether the library appended it, whether it is still in the library at the end
of the epoch (from `library.jsonl`), and how many later episodes' programs call it.
"""

from __future__ import annotations

import re
import threading
from collections.abc import Sequence
from typing import Any

from triplebus.bench.metrics import Learning, Row

__all__ = ["LearningLog", "epoch_learning"]


class LearningLog:
    """Summary-stage messages of a deployment, by episode id (module docstring)."""

    def __init__(self, node: Any) -> None:
        from triplebus.schemas import topics

        self._cond = threading.Condition()
        self._proposals: dict[str, tuple[str, str]] = {}
        self._verdicts: dict[str, Any] = {}
        self._subs = [
            node.subscribe(topics.rpc_reply_pattern(node.ns, "summarizer"), self.on_reply),
            node.subscribe(topics.skill_verdict(node.ns), self.on_verdict),
        ]

    def on_reply(self, msg: Any) -> None:
        from triplebus.schemas import RpcError, SkillProposal

        if isinstance(msg, SkillProposal):
            if msg.api is not None and msg.demo is not None:
                entry = (msg.api.name, msg.reason)
            else:
                entry = ("", msg.reason or "no complete proposal (no API or no demonstration)")
        elif isinstance(msg, RpcError) and msg.error_kind not in ("Busy", "Draining"):
            # (A Busy or Draining refusal is followed by the request on another instance.)
            entry = ("", f"the summarizer failed: {msg.error_kind}: {msg.message}")
        else:  # a critic's CritiqueResult: the verdict carries its outcome
            return
        with self._cond:
            self._proposals[msg.header.episode_id] = entry
            self._cond.notify_all()

    def on_verdict(self, msg: Any) -> None:
        with self._cond:
            self._verdicts[msg.header.episode_id] = msg
            self._cond.notify_all()

    def take(self, episode_id: str, summarized: bool, wait_s: float = 5.0) -> Learning | None:
        """The Summary stage of one finished episode, or None when it did not run.

        The summarizer's reply and the verdict reach the controller before the episode
        result in practice (the supervisor verifies after the reply and publishes the verdict
        before it answers), but on other links than the result; a missing one is waited for,
        up to `wait_s` (for a verdict only when a complete skill was proposed).
        """
        with self._cond:
            if not summarized:
                self._proposals.pop(episode_id, None)
                self._verdicts.pop(episode_id, None)
                return None

            def ready() -> bool:
                p = self._proposals.get(episode_id)
                return p is not None and (not p[0] or episode_id in self._verdicts)

            self._cond.wait_for(ready, timeout=wait_s)
            name, reason = self._proposals.pop(episode_id, ("", "no summarizer reply seen"))
            v = self._verdicts.pop(episode_id, None)
        if v is None:
            return Learning(proposed=name, reason=reason)
        return Learning(
            proposed=name,
            reason=reason,
            verified=bool(v.accepted),
            checks=dict(v.checks),
            reasons=list(v.reasons),
        )

    def close(self) -> None:
        for s in self._subs:
            s.close()


def _calls(code: str, name: str) -> bool:
    return re.search(rf"(?<![\w.]){re.escape(name)}\s*\(", code) is not None


def epoch_learning(
    rows: Sequence[Row], libraries: Sequence[dict[str, Any]]
) -> list[dict[str, Any]]:
    """Per (method, run, epoch) in order: the episodes, successes, summaries run, every skill
    proposed (API name, the task it came from, verified, the verification's reasons,
    appended, kept = in the library's API list after the epoch, used = episodes of later
    epochs whose program calls it), the other summaries' reasons, and the library after the
    epoch (version, demonstrations, APIs). JSON-able."""
    after: dict[tuple[str, int, int], dict[str, Any]] = {}
    for lib in libraries:
        after[(str(lib.get("method")), int(lib.get("run", 0)), int(lib.get("epoch", -1)))] = lib
    groups: dict[tuple[str, int, int], list[Row]] = {}
    for r in rows:
        groups.setdefault((r.method, r.run, r.epoch), []).append(r)
    out = []
    for (method, run, epoch), rs in sorted(groups.items()):
        lib = after.get((method, run, epoch), {})
        apis = set(lib.get("apis", []))
        later = [r for r in rows if r.method == method and r.run == run and r.epoch > epoch]
        proposals, others = [], []
        for r in sorted(rs, key=lambda r: r.index):
            ln = r.learning
            if ln is None:
                continue
            if not ln.proposed:
                others.append({"index": r.index, "reason": ln.reason})
                continue
            proposals.append(
                {
                    "api": ln.proposed,
                    "index": r.index,
                    "instruction": r.instruction,
                    "verified": ln.verified,
                    "checks": ln.checks,
                    "reasons": ln.reasons,
                    "appended": ln.proposed in r.learned,
                    "kept": ln.proposed in apis if lib else None,
                    "used_later": sum(1 for x in later if _calls(x.code, ln.proposed)),
                }
            )
        out.append(
            {
                "method": method,
                "run": run,
                "epoch": epoch,
                "episodes": len(rs),
                "successes": sum(1 for r in rs if r.success),
                "summarized": sum(1 for r in rs if r.learning is not None),
                "proposals": proposals,
                "no_proposal": others,
                "library": {k: lib[k] for k in ("version", "n_demos", "n_apis", "new") if k in lib},
            }
        )
    return out
