"""LLM secrets: the API key, from the role's local config or a `KEY=VALUE` env file.

Secrets never travel on the bus (a `ModelConfig` has no key field): each process reads its
own. This module is the one place that turns a secrets config into a key; it never reads the
process environment by itself (a caller that wants that passes `environ=os.environ`).

A key is bound to endpoints (`LLMSecrets.endpoints`): a role's key goes only to the base URLs
its own config names, so a hot swap (a message from the bus) that points the role elsewhere
makes it call there without the key.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from urllib.parse import urlsplit

import msgspec
from triplebus.llm._errors import LLMConfigError

__all__ = [
    "NO_API_KEY",
    "LLMSecrets",
    "endpoint_listed",
    "load_env_file",
    "resolve_api_key",
]

NO_API_KEY = "EMPTY"
"""Key sent when none is configured: local servers (vLLM, llama.cpp, Ollama) ignore it, and
the openai client must not fall back to reading OPENAI_API_KEY from the environment."""


class LLMSecrets(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Where a role's LLM API key comes from (a local config section, never a wire message).

    Attributes:
        api_key: the key itself; wins over `env_file`.
        env_file: path of a `KEY=VALUE` file (dotenv style) holding `api_key_var`.
        api_key_var: the variable holding the key in `env_file` (or in `environ`).
        endpoints: the base URLs the key may be sent to; a call to any other goes without
            it. None: wherever the config points (for a caller that writes the config
            itself; a role always binds its key to its own config's endpoints).
    """

    api_key: str = ""
    env_file: str = ""
    api_key_var: str = "OPENAI_API_KEY"
    endpoints: list[str] | None = None


_DEFAULT_PORTS = {"http": 80, "https": 443}


def _endpoint(url: str) -> tuple[str, str, int | None, str]:
    u = urlsplit(url.strip())
    scheme = u.scheme.lower()
    try:
        port = u.port or _DEFAULT_PORTS.get(scheme)
    except ValueError:  # a port that is not a number: matches nothing but itself
        port = None
    return scheme, (u.hostname or "").lower(), port, u.path.rstrip("/")


def endpoint_listed(url: str, listed: Sequence[str]) -> bool:
    """Whether base URL `url` is one of `listed`: the same scheme, host, port and path
    (case of scheme and host, a default port and a trailing slash do not matter). A URL
    whose host is empty never matches."""
    want = _endpoint(url)
    return bool(want[1]) and any(_endpoint(other) == want for other in listed)


def load_env_file(path: str | Path) -> dict[str, str]:
    """Parse a dotenv-style file: `KEY=VALUE` lines, `#` comments, optional `export `.

    Values may be wrapped in single or double quotes (stripped, no escape processing).

    Raises:
        LLMConfigError: the file is missing, unreadable, or has a line that is not `KEY=VALUE`.
    """
    p = Path(path).expanduser()
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise LLMConfigError(
            f"cannot read env file {str(p)!r}",
            expected="a readable file of KEY=VALUE lines",
            got=f"{type(e).__name__}: {e.strerror or e}",
            hint="Fix `env_file` in the role's secrets config or create the file (mode 600).",
        ) from e
    out: dict[str, str] = {}
    for lineno, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("export "):
            line = line[len("export ") :].lstrip()
        key, sep, value = line.partition("=")
        key, value = key.strip(), value.strip()
        if not sep or not key.replace("_", "a").isalnum():
            # The line may hold a secret: name the line, never echo it.
            raise LLMConfigError(
                f"bad line {lineno} in env file {str(p)!r}",
                expected="KEY=VALUE (KEY of letters, digits and _)",
                got=f"a line of {len(line)} characters without a valid KEY=",
                hint="Fix or comment out that line.",
            )
        if len(value) >= 2 and value[0] == value[-1] and value[0] in "'\"":
            value = value[1:-1]
        out[key] = value
    return out


def resolve_api_key(secrets: LLMSecrets | None, *, environ: Mapping[str, str] | None = None) -> str:
    """The API key to send: `api_key`, else `api_key_var` from `env_file`, else from `environ`.

    Args:
        secrets: the role's secrets config; None means "no key configured".
        environ: an environment mapping to consult last (e.g. `os.environ`), if the caller
            wants that; this module never reads the process environment itself.

    Returns `NO_API_KEY` when no source has one (fine for local servers; a hosted endpoint
    then answers 401, which `LLMHTTPError` explains).

    Raises:
        LLMConfigError: `env_file` is set but unreadable, malformed or lacks the variable.
    """
    if secrets is None:
        secrets = LLMSecrets()
    if secrets.api_key:
        return secrets.api_key
    if secrets.env_file:
        values = load_env_file(secrets.env_file)
        key = values.get(secrets.api_key_var, "")
        if key:
            return key
        # A file was configured on purpose: silently sending no key would hide the mistake.
        raise LLMConfigError(
            f"env file {secrets.env_file!r} has no {secrets.api_key_var}",
            expected=f"a non-empty {secrets.api_key_var}=... line",
            got=f"variables {sorted(values)}",
            hint="Add the key to the file or set `api_key_var` to the variable that holds it.",
        )
    if environ is not None:
        key = environ.get(secrets.api_key_var, "")
        if key:
            return key
    return NO_API_KEY
