"""The seccomp filter every policy process loads before its program runs.

A deny list, as the threat needs: the program keeps the calls an interpreter and numpy make
(memory, reading its pipe, clocks, signals to itself by the kernel) and loses every call
that reaches the network, another process, a namespace, the filesystem's structure, its
own identity or limits, or a rarely used kernel surface. Denied calls fail with EPERM, so a
program sees an ordinary error; another architecture's syscall ABI kills the process
(libseccomp's default for a foreign architecture).
"""

from __future__ import annotations

import ctypes.util
import errno
from typing import Any

__all__ = ["DENIED_SYSCALLS", "FCNTL_DENIED", "seccomp_filter"]

DENIED_SYSCALLS: tuple[str, ...] = (
    # no network, not even a unix socket to a peer found on the filesystem
    "socket", "socketpair", "connect", "bind", "listen", "accept", "accept4",
    # no new programs or processes, no other process's memory, no signals to others
    "execve", "execveat", "fork", "vfork", "clone", "clone3", "ptrace",
    "process_vm_readv", "process_vm_writev", "kill", "tkill", "tgkill", "rt_sigqueueinfo",
    "rt_tgsigqueueinfo", "pidfd_open", "pidfd_getfd", "pidfd_send_signal",
    # no way out of the namespaces and the filesystem view
    "setns", "unshare", "mount", "umount2", "pivot_root", "chroot", "move_mount",
    "open_tree", "fsopen", "fsmount", "fsconfig", "fspick", "mount_setattr",
    "open_by_handle_at", "name_to_handle_at",
    # limits and identity stay as set before the filter was loaded (prlimit64 only when it
    # sets a limit: glibc's getrlimit is prlimit64 with no new limit, see seccomp_filter)
    "setrlimit", "setuid", "setgid", "setreuid", "setregid", "setresuid",
    "setresgid", "setgroups", "setfsuid", "setfsgid", "capset", "personality",
    # kernel surfaces a policy has no use for
    "bpf", "perf_event_open", "userfaultfd", "io_uring_setup", "io_uring_enter",
    "io_uring_register", "keyctl", "add_key", "request_key", "kexec_load",
    "kexec_file_load", "init_module", "finit_module", "delete_module", "reboot", "swapon",
    "swapoff", "acct", "syslog", "quotactl", "iopl", "ioperm", "modify_ldt", "mknod",
    "mknodat", "memfd_create", "sethostname", "setdomainname", "settimeofday",
    "clock_settime", "clock_adjtime", "adjtimex", "vhangup", "lookup_dcookie",
    "fanotify_init", "move_pages", "migrate_pages",
    # another process's scheduling (the zygote's: every later program would inherit it)
    "setpriority", "sched_setaffinity", "sched_setscheduler", "sched_setparam",
    "sched_setattr", "ioprio_set",
    # SysV and POSIX IPC: objects in the zygote's IPC namespace outlive the program, and
    # shared memory is not bounded by its address-space limit
    "shmget", "shmat", "shmctl", "shmdt", "msgget", "msgsnd", "msgrcv", "msgctl", "semget",
    "semop", "semtimedop", "semctl", "mq_open", "mq_unlink", "mq_timedsend",
    "mq_timedreceive", "mq_notify", "mq_getsetattr",
)  # fmt: skip
"""Refused with EPERM once a policy process has loaded its filter, as are `prlimit64` when it
would set a limit and the `fcntl` commands in `FCNTL_DENIED`; all other calls pass."""

FCNTL_DENIED: tuple[int, ...] = (8, 10, 15)
"""F_SETOWN, F_SETSIG, F_SETOWN_EX."""


def seccomp_filter(libs: dict[str, str]) -> Any:
    """A libseccomp filter (not yet loaded) denying `DENIED_SYSCALLS`.

    Args:
        libs: absolute paths of "c" and "seccomp" (the sandbox cannot search for them).
    """
    # The view has no ldconfig, so ctypes cannot search for libraries: the worker resolved
    # them on the host and passed the paths.
    ctypes.util.find_library = lambda name: libs.get(name)
    import pyseccomp

    flt = pyseccomp.SyscallFilter(pyseccomp.ALLOW)
    deny = pyseccomp.ERRNO(errno.EPERM)
    for name in DENIED_SYSCALLS:
        try:
            flt.add_rule(deny, name)
        except (OSError, RuntimeError) as exc:
            # A name this architecture lacks (aarch64 has no fork) leaves nothing to deny;
            # any other failure is a filter we cannot vouch for.
            if pyseccomp.resolve_syscall(pyseccomp.Arch.NATIVE, name) >= 0:
                raise RuntimeError(f"cannot deny {name}: {exc}") from exc
    # prlimit64(pid, resource, new_limit, old_limit): refused when new_limit is not NULL.
    flt.add_rule(deny, "prlimit64", pyseccomp.Arg(2, pyseccomp.NE, 0))
    # fcntl(fd, cmd, ...): no F_SETOWN / F_SETSIG / F_SETOWN_EX, through which the kernel
    # would signal another process (the zygote) on the program's behalf.
    # The kernel reads the command as a 32-bit int: compare only the low 32 bits, or
    # `(1 << 32) | F_SETOWN` would pass.
    for cmd in FCNTL_DENIED:
        flt.add_rule(deny, "fcntl", pyseccomp.Arg(1, pyseccomp.MASKED_EQ, 0xFFFFFFFF, cmd))
    return flt
