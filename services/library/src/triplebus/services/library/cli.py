"""`triplebus library …`: inspect and manage a library database from the shell.

    triplebus library list                 every demonstration (id, source, task)
    triplebus library show ID              one demonstration (or `api:NAME`, or `version:N`)
    triplebus library search QUERY [-k N]  what retrieval returns for a minimal task
    triplebus library history [-n N]       the latest versions
    triplebus library reset [--no-seed]    drop learned items, restore the seed

Every command takes ``--data-dir`` (or ``--config FILE``) to pick the database.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from triplebus.runtime import load_config
from triplebus.services.library._config import LibraryConfig
from triplebus.services.library._errors import LibraryError, UnknownDemo
from triplebus.services.library._library import Library
from triplebus.services.library._service import open_library
from triplebus.services.library._store import LibraryStore

__all__ = ["register", "run"]


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the `library` command (with its sub-commands) to an argparse subparsers object."""
    p: argparse.ArgumentParser = subparsers.add_parser(
        "library", help="inspect or reset the demonstration/API library", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--config", help="LibraryConfig TOML file")
    p.add_argument("--data-dir", help="the library's data directory (overrides the config)")
    p.add_argument("--embedder", choices=("minilm", "hash"), help="override the config's embedder")
    sub = p.add_subparsers(dest="library_cmd", required=True)
    sub.add_parser("list", help="list demonstrations")
    show = sub.add_parser("show", help="show a demonstration, `api:NAME` or `version:N`")
    show.add_argument("item")
    search = sub.add_parser("search", help="retrieve demonstrations for a minimal task")
    search.add_argument("query", nargs="+", help="one or more minimal tasks (quote each)")
    search.add_argument("-k", type=int, default=0, help="demonstrations per query")
    hist = sub.add_parser("history", help="latest versions")
    hist.add_argument("-n", type=int, default=20)
    reset = sub.add_parser("reset", help="drop every demonstration and learned API, re-seed")
    reset.add_argument("--no-seed", action="store_true", help="leave the library empty")
    p.set_defaults(func=run)
    return p


def _config(args: argparse.Namespace) -> LibraryConfig:
    overrides = []
    if args.data_dir:
        overrides.append(f"data_dir={args.data_dir}")
    if args.embedder:
        overrides.append(f"embedder={args.embedder}")
    return load_config(LibraryConfig, args.config, overrides)


def _open_full(cfg: LibraryConfig) -> Library:
    return open_library(cfg)


def run(args: argparse.Namespace) -> int:
    """Run the `library` sub-command `args.library_cmd`; returns the exit status."""
    cfg = _config(args)
    out = sys.stdout
    try:
        cmd = args.library_cmd
        if cmd in ("list", "show", "history") and cfg.db_path.exists():
            # Read-only commands on an existing file need no model (saves seconds of loading).
            store = LibraryStore(cfg.db_path)
            try:
                return _read_only(cmd, args, store, out)
            finally:
                store.close()
        with _open_full(cfg) as lib:
            if cmd in ("list", "show", "history"):
                return _read_only(cmd, args, lib.store, out)
            if cmd == "search":
                hits = lib.retrieve(args.query, args.k if args.k > 0 else cfg.k, merge=cfg.merge)
                for h in hits:
                    out.write(f"{h.score:.3f}  {h.demo.id:<36} {h.demo.task}\n")
                return 0
            if cmd == "reset":
                change = lib.reset(seed=not args.no_seed)
                out.write(
                    f"reset to version {change.version}: {len(lib.demos())} demonstrations, "
                    f"{len(lib.apis())} APIs\n"
                )
                return 0
    except LibraryError as exc:
        print(f"triplebus library: {exc}", file=sys.stderr)
        return 1
    raise AssertionError(f"unhandled sub-command {args.library_cmd}")


def _brief(keys: list[str], shown: int = 4) -> str:
    more = f" … (+{len(keys) - shown} more)" if len(keys) > shown else ""
    return "[" + ", ".join(keys[:shown]) + more + "]"


def _read_only(cmd: str, args: argparse.Namespace, store: LibraryStore, out: Any) -> int:
    if cmd == "list":
        demos = store.demos("", 0)
        for sd in demos:
            d = sd.demo
            out.write(f"{d.id:<36} {d.source:<8} {d.task}\n")
        out.write(f"-- {len(demos)} demonstrations, {len(store.apis())} APIs, "
                  f"version {store.version}\n")  # fmt: skip
        return 0
    if cmd == "history":
        for c in store.history(args.n):
            out.write(f"v{c.version:<5} {c.reason:<22} +{_brief(c.added)} -{_brief(c.deleted)}\n")
        return 0
    item: str = args.item
    if item.startswith("api:"):
        name = item[4:]
        api = next((a for a in store.apis() if a.name == name), None)
        if api is None:
            names = ", ".join(a.name for a in store.apis())
            print(f"triplebus library: no API {name!r}; APIs: {names}", file=sys.stderr)
            return 1
        out.write(f"{api.signature}   ({'built-in' if api.builtin else 'learned'})\n{api.doc}\n")
        if api.source:
            out.write(f"\n{api.source}")
        return 0
    if item.startswith("version:"):
        for op, kind, key, payload in store.changes(int(item[8:])):
            out.write(f"{op} {kind} {key}\n{json.dumps(json.loads(payload), indent=2)}\n")
        return 0
    by_id = {sd.demo.id: sd.demo for sd in store.demos("", 0)}
    demo = by_id.get(item)
    if demo is None:
        raise UnknownDemo(item, len(by_id))
    out.write(
        f"id:      {demo.id}\nsource:  {demo.source}\ntask:    {demo.task}\n"
        f"apis:    {', '.join(demo.apis)}\nthought: {demo.thought}\n\n{demo.code}\n"
    )
    return 0
