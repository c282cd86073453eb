"""`triplebus bench solver`: what a real model writes for the solver, and what the parser,
the retry of cut-off answers, stop sequences and context fitting make of it.

Each recorded first-attempt `SolveRequest` of an MCAP log (any `bench ldip` or `demo` run)
is sent to the model through the solver's own prompt and parser, once per variant:

- `plain`: the role's config as it is;
- `stop`: the same with stop sequences (default: the closing fence followed by a blank line,
  where models start explaining the code they just wrote);
- `unfitted` / `fitted` (with `--context N`): the prompt sent as it is, or shrunk to fit an
  N-token context window (the server must have been started with that `n_ctx`).

Per variant it counts how the code was written (one block, several, unclosed, bare), what
was repaired, what was refused and why, the static check's refusals, cut-off answers and
their retries, and the tokens and time the answers took.
"""

from __future__ import annotations

import statistics
import struct
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

import msgspec
from mcap.exceptions import McapError
from mcap.reader import make_reader
from triplebus.agents.solver.prompt import PROMPT, parse_answer
from triplebus.llm import ExchangeRecord, LLMClient, LLMError, LLMMalformedResponse
from triplebus.policy.api import BUILTIN_API_NAMES, ENCAPSULATED_API_NAMES
from triplebus.policy.check import check_code
from triplebus.schemas import ModelConfig, SolveRequest
from triplebus.schemas.errors import TriplebusError

__all__ = ["LogUnreadable", "read_solve_requests", "run_bench"]

DEFAULT_STOP = ["```\n\n"]


class LogUnreadable(TriplebusError):
    """The log given to `bench solver` is missing or not an MCAP file."""


def read_solve_requests(path: str | Path) -> Iterator[SolveRequest]:
    """The first-attempt `SolveRequest`s of an MCAP log, in recorded order, each once.

    Raises:
        LogUnreadable: no such file, or not MCAP.
    """
    try:
        yield from _solve_requests(path)
    except (OSError, ValueError, struct.error, McapError) as e:
        raise LogUnreadable(f"cannot read solve requests from {path}: {e}") from e


def _solve_requests(path: str | Path) -> Iterator[SolveRequest]:
    decode = msgspec.json.Decoder(SolveRequest)
    seen: set[str] = set()
    with open(path, "rb") as f:
        for schema, _, message in make_reader(f).iter_messages():
            if schema is None or "SolveRequest" not in schema.name:
                continue
            try:
                req = decode.decode(message.data)
            except msgspec.ValidationError:
                continue  # another type on a union channel
            if req.attempt == 1 and not req.feedback and req.header.msg_id not in seen:
                seen.add(req.header.msg_id)
                yield req


def _variant(
    name: str, cfg: ModelConfig, requests: Sequence[SolveRequest], progress: bool
) -> dict[str, Any]:
    records: list[ExchangeRecord] = []
    client = LLMClient(cfg, role="solver", on_exchange=records.append)
    api_extra = BUILTIN_API_NAMES - ENCAPSULATED_API_NAMES
    forms: Counter[str] = Counter()
    repairs: Counter[str] = Counter()
    refused: Counter[str] = Counter()
    examples: dict[str, str] = {}
    checked_out = 0
    demos_sent: list[int] = []
    latencies: list[float] = []
    t0 = time.monotonic()
    for i, req in enumerate(requests, start=1):
        if progress:
            print(f"  {name}: {i}/{len(requests)}", file=sys.stderr, flush=True)
        before = len(records)
        t = time.monotonic()
        try:
            reply = client.ask(PROMPT, req)
            answer = parse_answer(reply.text)
        except LLMMalformedResponse as e:
            why = e.hint.split(":")[0]
            refused[why] += 1
            examples.setdefault(why, e.raw[:400])
            continue
        except LLMError as e:
            why = f"{type(e).__name__}: {e.summary}"
            refused[why] += 1
            continue
        finally:
            latencies.append(time.monotonic() - t)
            sent = [r for r in records[before:] if isinstance(r.request, SolveRequest)]
            if sent and isinstance(sent[-1].request, SolveRequest):
                demos_sent.append(len(sent[-1].request.demos))
        forms[answer.form] += 1
        repairs.update(answer.repairs)
        names = api_extra | {a.name for a in req.apis}
        if check_code(answer.code, api_names=names):
            checked_out += 1
    client.close()
    ok = [r for r in records if not r.error]
    completion = [r.completion_tokens for r in ok]
    gen_s = sum(r.latency_s for r in ok)
    return {
        "variant": name,
        "requests": len(requests),
        "parsed": sum(forms.values()),
        "forms": dict(forms),
        "repairs": dict(repairs),
        "refused": dict(refused),
        "refused_examples": examples,
        "static_check_refused": checked_out,
        "calls": len(records),
        "cut_off": sum(1 for r in records if r.error.startswith("LLMTruncated")),
        "demos_sent_mean": statistics.fmean(demos_sent) if demos_sent else 0.0,
        "demos_given_mean": statistics.fmean(len(r.demos) for r in requests) if requests else 0,
        "prompt_tokens_mean": statistics.fmean(r.prompt_tokens for r in ok) if ok else 0.0,
        "completion_tokens_mean": statistics.fmean(completion) if completion else 0.0,
        "latency_s_median": statistics.median(latencies) if latencies else 0.0,
        "tokens_per_s": sum(completion) / gen_s if gen_s else 0.0,
        "wall_s": time.monotonic() - t0,
    }


def run_bench(
    log: str | Path,
    cfg: ModelConfig,
    *,
    limit: int = 0,
    stop: Sequence[str] = tuple(DEFAULT_STOP),
    context: int = 0,
    progress: bool = True,
) -> dict[str, Any]:
    """Send the log's first-attempt solve requests to `cfg`'s model, once per variant."""
    requests = list(read_solve_requests(log))
    if limit:
        requests = requests[:limit]
    plain = msgspec.structs.replace(cfg, stop=[], context_tokens=0)
    variants = [("plain", plain), ("stop", msgspec.structs.replace(plain, stop=list(stop)))]
    if context:
        variants = [
            ("unfitted", plain),
            ("fitted", msgspec.structs.replace(plain, context_tokens=context)),
        ]
    return {
        "log": str(log),
        "model": cfg.model,
        "base_url": cfg.base_url,
        "max_tokens": cfg.max_tokens,
        "stop": list(stop),
        "context": context,
        "variants": [_variant(n, c, requests, progress) for n, c in variants],
    }


def format_table(fig: dict[str, Any]) -> str:
    """The figures as a plain-text table, one column per variant."""
    vs = fig["variants"]
    rows: list[tuple[str, Callable[[dict[str, Any]], object]]] = [
        ("requests", lambda v: v["requests"]),
        ("parsed", lambda v: v["parsed"]),
        ("  one block", lambda v: v["forms"].get("block", 0)),
        ("  several blocks", lambda v: v["forms"].get("blocks", 0)),
        ("  unclosed fence", lambda v: v["forms"].get("unclosed", 0)),
        ("  no fence", lambda v: v["forms"].get("bare", 0)),
        ("repaired", lambda v: sum(v["repairs"].values())),
        ("refused", lambda v: sum(v["refused"].values())),
        ("static check refused", lambda v: v["static_check_refused"]),
        ("calls (with retries)", lambda v: v["calls"]),
        ("cut off at max_tokens", lambda v: v["cut_off"]),
        ("demos given / sent", lambda v: f"{v['demos_given_mean']:.1f}/{v['demos_sent_mean']:.1f}"),
        ("prompt tokens (mean)", lambda v: f"{v['prompt_tokens_mean']:.0f}"),
        ("answer tokens (mean)", lambda v: f"{v['completion_tokens_mean']:.0f}"),
        ("latency p50 (s)", lambda v: f"{v['latency_s_median']:.1f}"),
        ("answer tokens/s", lambda v: f"{v['tokens_per_s']:.1f}"),
    ]
    width = max(len(r[0]) for r in rows) + 2
    out = [f"{fig['model']} at {fig['base_url']}, max_tokens {fig['max_tokens']}"]
    out.append("".ljust(width) + "".join(v["variant"].rjust(12) for v in vs))
    for label, get in rows:
        out.append(label.ljust(width) + "".join(str(get(v)).rjust(12) for v in vs))
    for v in vs:
        for why, n in v["refused"].items():
            out.append(f"{v['variant']}: refused {n}x: {why}")
        for what, n in v["repairs"].items():
            out.append(f"{v['variant']}: repaired {n}x: {what}")
    return "\n".join(out)
