"""Per-sender sequence tracking: which `header.seq` numbers never arrived."""

from __future__ import annotations

from typing import Any

import msgspec

__all__ = ["GapTracker", "SenderGaps"]

_MAX_RANGES = 256  # per sender; beyond this only the count is kept (a pathological link)


class SenderGaps(msgspec.Struct, kw_only=True):
    """What one sender's sequence numbers looked like within one file.

    `missing` counts sequence numbers between the first and last seen that never arrived
    (late arrivals fill their gap again); `ranges` lists them as inclusive [lo, hi] pairs
    while there are few. `first` > 1 means the log starts after the sender did. `explained`
    counts those the sender itself said may be lost (its `reconnected` event after a time
    without a link to the bus): not missing, accounted for.
    """

    first: int
    last: int
    received: int = 0
    missing: int = 0
    duplicates: int = 0
    reordered: int = 0
    unsent: int = 0
    explained: int = 0
    ranges: list[list[int]] = []
    explained_ranges: list[list[int]] = []
    ranges_truncated: bool = False


class GapTracker:
    """Counts gaps in each sender's `seq` (not thread-safe: the writer thread owns it).

    A sender's seq counts every header it made, so a header built but never published would
    look like a gap too. Nodes publish every header they build, except a request nobody was
    there to take: they say so in an `unsent` event, and `observe_unsent` accounts for it.
    """

    def __init__(self, previous_last: dict[str, int] | None = None) -> None:
        self._senders: dict[str, SenderGaps] = {}
        # Last seq per sender in the previous file of a rotation: continuity across files.
        self._previous_last = dict(previous_last or {})

    def observe(self, sender: str, seq: int) -> None:
        """Account for one message of `sender` with sequence number `seq`."""
        s = self._senders.get(sender)
        if s is None:
            prev = self._previous_last.get(sender)
            s = SenderGaps(first=seq, last=seq, received=1)
            if prev is not None and seq > prev + 1:
                s.first = prev + 1
                self._add_gap(s, prev + 1, seq - 1)
            self._senders[sender] = s
            return
        s.received += 1
        if seq == s.last + 1:
            s.last = seq
        elif seq > s.last:
            self._add_gap(s, s.last + 1, seq - 1)
            s.last = seq
        elif seq < s.first:
            # Older than anything seen: the sender's earlier traffic reached us late.
            if seq + 1 < s.first:
                self._add_gap(s, seq + 1, s.first - 1)
            s.first = seq
            s.reordered += 1
        elif self._fill(s, seq):
            s.reordered += 1
        elif self._late(s, seq):
            s.reordered += 1  # told as possibly lost, and it arrived after all
        else:
            s.duplicates += 1
            s.received -= 1

    def observe_unsent(self, sender: str, seq: int) -> None:
        """`sender` reports that it never published `seq`: not a gap, counted as `unsent`."""
        s = self._senders.get(sender)
        if s is not None and s.first <= seq <= s.last and self._fill(s, seq):
            s.unsent += 1  # the usual order: the report came after the number it explains
            return
        self.observe(sender, seq)
        s = self._senders[sender]
        s.received -= 1
        s.unsent += 1

    def observe_explained(self, sender: str, lo: int, hi: int) -> int:
        """`sender` says its numbers `lo`..`hi` may be lost (it was cut off the bus): those
        of them that are missing now count as `explained`. Returns how many."""
        s = self._senders.get(sender)
        if s is None or hi < lo:
            return 0
        kept: list[list[int]] = []
        n = 0
        for a, b in s.ranges:
            x, y = max(a, lo), min(b, hi)
            if x > y:
                kept.append([a, b])
                continue
            n += y - x + 1
            if a < x:
                kept.append([a, x - 1])
            if y < b:
                kept.append([y + 1, b])
        s.ranges = kept
        s.missing -= n
        s.explained += n
        if n and len(s.explained_ranges) < _MAX_RANGES:
            s.explained_ranges.append([lo, hi])
        return n

    @staticmethod
    def _late(s: SenderGaps, seq: int) -> bool:
        """`seq` was counted as explained (told lost) and arrived late: it is received."""
        if s.explained <= 0 or not any(lo <= seq <= hi for lo, hi in s.explained_ranges):
            return False
        s.explained -= 1
        return True

    @staticmethod
    def _add_gap(s: SenderGaps, lo: int, hi: int) -> None:
        s.missing += hi - lo + 1
        if len(s.ranges) < _MAX_RANGES:
            s.ranges.append([lo, hi])
        else:
            s.ranges_truncated = True

    @staticmethod
    def _fill(s: SenderGaps, seq: int) -> bool:
        for i, (lo, hi) in enumerate(s.ranges):
            if lo <= seq <= hi:
                s.missing -= 1
                pieces = [[lo, seq - 1]] if lo < seq else []
                if seq < hi:
                    pieces.append([seq + 1, hi])
                s.ranges[i : i + 1] = pieces
                return True
        if s.ranges_truncated and s.missing > sum(h - lo + 1 for lo, h in s.ranges):
            s.missing -= 1  # fell into an unlisted range
            return True
        return False

    def last_seqs(self) -> dict[str, int]:
        """Highest seq seen per sender (seed of the next file's tracker)."""
        out = dict(self._previous_last)
        out.update({k: v.last for k, v in self._senders.items()})
        return out

    @property
    def missing_total(self) -> int:
        return sum(s.missing for s in self._senders.values())

    def report(self) -> dict[str, Any]:
        """The full report (what goes into `gaps.json`)."""
        senders = {k: msgspec.to_builtins(v) for k, v in sorted(self._senders.items())}
        return {
            "complete": self.missing_total == 0,
            "missing_total": self.missing_total,
            "explained_total": sum(s.explained for s in self._senders.values()),
            "senders": senders,
        }

    def metadata(self) -> dict[str, str]:
        """The report flattened to MCAP metadata (string to string)."""
        out = {
            "complete": "true" if self.missing_total == 0 else "false",
            "missing_total": str(self.missing_total),
            "explained_total": str(sum(s.explained for s in self._senders.values())),
            "senders": str(len(self._senders)),
        }
        for name, s in sorted(self._senders.items()):
            out[f"sender.{name}"] = (
                f"first={s.first} last={s.last} received={s.received} missing={s.missing}"
                f" duplicates={s.duplicates} reordered={s.reordered} unsent={s.unsent}"
                f" explained={s.explained}"
            )
        return out
