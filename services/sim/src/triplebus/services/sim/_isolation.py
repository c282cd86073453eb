"""How the sim worker starts the sandbox its policy processes are forked in (the host side).

The sandbox is built from stock Linux tools only (util-linux's `unshare`, `mount` and
`setpriv`, and `/bin/sh`), so nothing beyond Python and pip is needed to run it:

1. `unshare --mount --pid --fork --kill-child --net --ipc --uts` (plus `--user
   --map-root-user` when the worker is not root) gives the sandbox its own namespaces: no
   network but a down loopback, no other processes, no shared IPC, its own UTS namespace;
2. inside, a shell script mounts a small tmpfs as the new root, binds into it, read-only,
   exactly what the interpreter, numpy, msgspec, pyseccomp and `triplebus.policy` need (and
   `setpriv`), then makes the root itself read-only: there is no writable place at all, no
   `/proc`, no `/dev`, no `/etc` but the loader's cache;
3. `unshare --root` changes into that root and `setpriv` drops to an unprivileged user (as
   root: uid/gid 65534 by default, no groups; as a user: the user namespace's root, which is
   the unprivileged user outside), empties the capability bounding and inheritable sets and
   sets no_new_privs, then starts the zygote (`triplebus.policy._zygote`);
4. each policy process the zygote forks sets its rlimits and loads a seccomp filter
   (`DENIED_SYSCALLS`) before the program runs.

When any step fails the worker refuses to execute (fail closed) and says why;
`unsafe_no_isolation` runs the zygote as a plain child instead, for development only.
"""

from __future__ import annotations

import ctypes.util
import json
import os
import shlex
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from triplebus.policy.seccomp import DENIED_SYSCALLS

__all__ = ["SANDBOX_UID", "ZygoteCommand", "root_entries", "zygote_command"]

SANDBOX_UID = 65534
"""uid and gid of the policy processes when the worker runs as root ("nobody" on most hosts)."""

_ROOT_CANDIDATES = ("/mnt", "/media", "/srv", "/opt", "/home")
_TMPFS_OPTIONS = "size=1m,nr_inodes=4096,mode=0755,nosuid,nodev"
_HIDE = "mode=0555,nosuid,nodev,noexec"


@dataclass(frozen=True, slots=True)
class ZygoteCommand:
    """The argv that starts a zygote, and what the sandbox it runs in holds."""

    argv: list[str]
    isolation: str
    """What holds around each program, as reported in every `ExecuteResult`."""
    view: tuple[str, ...] = ()
    """Host paths bound read-only into the sandbox's filesystem (empty: no view)."""


def root_entries(view: tuple[str, ...]) -> set[str]:
    """The names in the sandbox's `/`: the first component of every bound path, and the
    host's top-level links to /usr (merged-/usr hosts) that the loader path goes through."""
    links = {
        t for t in ("/lib", "/lib64", "/lib32", "/libx32", "/bin", "/sbin") if os.path.islink(t)
    }
    return {p.split("/")[1] for p in view} | {t[1:] for t in links}


def _module_path(name: str) -> Path:
    module = __import__(name, fromlist=["_"])
    file = Path(str(module.__file__))
    return file.parent if file.name == "__init__.py" else file


def _mapped_files() -> list[str]:
    """Files mapped into this process (its interpreter and the shared libraries it loaded)."""
    files: list[str] = []
    for line in Path("/proc/self/maps").read_text().splitlines():
        fields = line.split(maxsplit=5)
        if len(fields) == 6 and fields[5].startswith("/") and fields[5] not in files:
            files.append(fields[5])
    return files


def _library(name: str) -> str:
    # A path the zygote can hand to ctypes: it cannot search (the view has no ldconfig).
    found = ctypes.util.find_library(name)
    if found is None:
        raise FileNotFoundError(f"lib{name} is not installed")
    if os.path.isabs(found):
        return found
    for path in _mapped_files():
        if Path(path).name == found:
            return path
    for d in _library_dirs():
        if (Path(d) / found).exists():
            return str(Path(d) / found)
    return found


def _library_dirs() -> list[str]:
    # The directories of the C library and the dynamic loader this interpreter runs on.
    dirs: list[str] = []
    for path in _mapped_files():
        name = Path(path).name
        if name.startswith(("libc.so", "libc-", "ld-linux", "ld-musl")):
            d = str(Path(path).parent)
            if d not in dirs:
                dirs.append(d)
    return dirs


def _python_parts() -> tuple[str, list[str], list[str]]:
    """(interpreter, paths to bind, sys.path of the zygote)."""
    exe = os.path.realpath(sys.executable)
    stdlib = str(Path(os.__file__).parent)
    binds = [exe, stdlib]
    binds += [f for f in _mapped_files() if Path(f).name.startswith("libpython")]
    path = [stdlib, str(Path(stdlib) / "lib-dynload")]
    for module in ("numpy", "msgspec", "pyseccomp", "triplebus.policy"):
        where = _module_path(module)
        binds.append(str(where))
        root = where.parent.parent if module == "triplebus.policy" else where.parent
        if str(root) not in path:
            path.append(str(root))
        libs = where.parent / f"{module}.libs"  # wheels' vendored shared libraries
        if libs.is_dir():
            binds.append(str(libs))
    return exe, binds, path


def _boot(path: list[str]) -> str:
    return f"import sys; sys.path[:] = {path!r}; from triplebus.policy._zygote import main; main()"


def _tool(name: str) -> str:
    found = shutil.which(name, path="/usr/bin:/bin:/usr/sbin:/sbin")
    if found is None:
        raise FileNotFoundError(f"`{name}` (util-linux) is not installed")
    return found


def _mount_script(root: str, binds: list[str], hidden: list[str]) -> list[str]:
    q = shlex.quote
    lines = ["set -eu", f"mount -t tmpfs -o {_TMPFS_OPTIONS} triplebus-sandbox {q(root)}"]
    for top in ("/lib", "/lib64", "/lib32", "/libx32", "/bin", "/sbin"):
        # merged-/usr hosts: the loader path in every binary goes through these links
        if os.path.islink(top):
            lines.append(f"ln -s {q(os.readlink(top))} {q(root + top)}")
    for src in binds:
        dst = root + src
        if os.path.isdir(src):
            lines.append(f"mkdir -p {q(dst)}")
        else:
            lines.append(f"mkdir -p {q(str(Path(dst).parent))} && : > {q(dst)}")
        lines.append(f"mount --bind -o ro,nosuid,nodev {q(src)} {q(dst)}")
    for path in hidden:
        # inside a bound directory, but not needed: an empty read-only tmpfs covers it
        lines.append(
            f"mount -t tmpfs -o ro,size=4k,nr_inodes=1,{_HIDE} triplebus-empty {q(root + path)}"
        )
    lines.append(f"mount -o remount,ro,bind {q(root)}")
    return lines


def _real_path_binds(paths: list[str]) -> list[str]:
    # Bind each path as the host resolves it, once; a path inside another bound one is
    # already there (and could not be mounted on: the outer bind is read-only).
    real = sorted({os.path.realpath(p) for p in paths if os.path.exists(p)})
    out: list[str] = []
    for p in real:
        if not any(p.startswith(q + "/") for q in out):
            out.append(p)
    return out


def zygote_command(
    ctrl_fd: int, *, unsafe: bool = False, uid: int = SANDBOX_UID, seccomp: bool = True
) -> ZygoteCommand:
    """The command that starts a zygote serving the control socket `ctrl_fd`.

    Args:
        ctrl_fd: the zygote's end of the worker's control socket (inherited).
        unsafe: no namespaces, no view, no user change (development only).
        uid: the user (and group) policy processes run as when the worker is root.
        seccomp: load the seccomp filter in each policy process; only the isolation tests
            turn it off, to test the namespaces on their own.

    Raises:
        FileNotFoundError: a tool or library the sandbox needs is missing (the message
            names it).
    """
    exe, binds, path = _python_parts()
    libs = {"c": _library("c"), "seccomp": _library("seccomp")}
    config = json.dumps({"ctrl_fd": ctrl_fd, "libs": libs, "seccomp": seccomp})
    # -s -S: no user site, no site-packages (sys.path is set by _boot), and no -I,
    # so that the one variable the worker sets, PYTHONHASHSEED, still applies.
    python = [exe, "-s", "-S", "-B", "-c", _boot(path), config]
    if unsafe:
        return ZygoteCommand(
            python,
            "UNSAFE (unsafe_no_isolation = true): policy processes are forked per program "
            f"with rlimits{' and seccomp' if seccomp else ''}, but share the worker's user "
            f"({os.getuid()}), filesystem and namespaces",
        )
    setpriv, unshare = _tool("setpriv"), _tool("unshare")
    binds += [*_library_dirs(), libs["seccomp"], setpriv]
    # the loader's cache, and the directory of the loader's compatibility links
    binds += [p for p in ("/etc/ld.so.cache", "/usr/lib64") if os.path.exists(p)]
    view = _real_path_binds(binds)
    # The root is mounted over an existing directory, which then hides what it held: it must
    # not be one the view is bound from.
    free = [
        d
        for d in _ROOT_CANDIDATES
        if os.path.isdir(d) and not any(v == d or v.startswith(d + "/") for v in view)
    ]
    if not free:
        tried = ", ".join(_ROOT_CANDIDATES)
        raise FileNotFoundError(f"no directory to mount the sandbox's root on (tried {tried})")
    root = free[0]
    as_root = os.geteuid() == 0
    drop = [setpriv, "--bounding-set=-all", "--inh-caps=-all", "--no-new-privs"]
    if as_root:
        drop[1:1] = [f"--reuid={uid}", f"--regid={uid}", "--clear-groups"]
        who = f"uid/gid {uid}, no groups"
    else:
        who = f"the root of a user namespace (uid {os.getuid()} outside)"
    # The standard library's own site-packages (the host interpreter's third-party packages):
    # numpy, msgspec and pyseccomp are bound on their own.
    # (Not when one of those lives there: an interpreter without a virtual environment.)
    site = os.path.realpath(os.path.join(os.path.dirname(os.__file__), "site-packages"))
    needed_there = any(os.path.realpath(b).startswith(site + os.sep) for b in binds)
    hidden = [site] if os.path.isdir(site) and not needed_there else []
    script = [
        *_mount_script(root, view, hidden),
        shlex.join([unshare, f"--root={root}", "--wd=/", "--", *drop, "--", *python]),
    ]
    script[-1] = "exec " + script[-1]
    namespaces = ["--mount", "--pid", "--fork", "--kill-child", "--net", "--ipc", "--uts"]
    if not as_root:
        namespaces += ["--user", "--map-root-user"]
    argv = [unshare, *namespaces, "--", "/bin/sh", "-c", "\n".join(script)]
    filtered = (
        f"seccomp ({len(DENIED_SYSCALLS) + 2} syscalls denied or limited)"
        if seccomp
        else "NO seccomp"
    )
    spaces = "pid, mount, net, ipc, uts" + ("" if as_root else ", user")
    return ZygoteCommand(
        argv,
        f"namespaces ({spaces}), read-only view of {len(view)} paths, {who}, no capabilities, "
        f"no_new_privs, {filtered}, fresh process per program",
        tuple(view),
    )
