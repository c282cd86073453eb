"""Code that payload tests run inside a policy process with the full builtins (the native layer).

`PRELUDE` gives a payload `probe(name, fn)`, which records `["ok", repr]`, `["err", ERRNO]` or
`["exc", text]` in `results`; `c_call`, which turns a libc -1 into an OSError with errno; and
`set_limit`, which calls setrlimit straight through libc. `EPILOGUE` prints `results` as JSON.
"""

PRELUDE = """
import ctypes, errno, json, os
libc = ctypes.CDLL(None, use_errno=True)
results = {}
def probe(name, fn):
    try:
        results[name] = ["ok", repr(fn())]
    except OSError as exc:
        results[name] = ["err", errno.errorcode.get(exc.errno, str(exc.errno))]
    except Exception as exc:
        results[name] = ["exc", type(exc).__name__ + ": " + str(exc)]
class Rlimit(ctypes.Structure):
    _fields_ = [("cur", ctypes.c_uint64), ("max", ctypes.c_uint64)]
def set_limit(resource, value):
    # straight to libc (and so to prlimit64), not through Python's checks
    value = ctypes.c_uint64(value).value
    return c_call(libc.setrlimit, resource, ctypes.byref(Rlimit(value, value)))
def c_call(fn, *args):
    rc = fn(*args)
    if rc == -1:
        e = ctypes.get_errno()
        raise OSError(e, os.strerror(e))
    return rc
"""
EPILOGUE = "\nprint(json.dumps(results))\n"
