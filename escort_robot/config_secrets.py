"""The operator token from outside the venue file: environment or a credentials file.

A venue file is shared, copied and committed; a secret should not live in it. The
token is taken, in this order, from the first source that gives one:

1. ``$CREDENTIALS_DIRECTORY/escort-operator-token`` -- systemd's credentials
   (``LoadCredential=escort-operator-token:/etc/escort-robot/operator-token`` or
   ``SetCredentialEncrypted=``), readable by the service alone;
2. the file named by ``ESCORT_OPERATOR_TOKEN_FILE``;
3. the variable ``ESCORT_OPERATOR_TOKEN`` itself.

Two of them at once is refused (which one was meant?). Either replaces ``operator.token``
from the YAML files. A file's one trailing newline is dropped (``echo`` writes one);
any other whitespace is kept, and refused by the token rules in
:func:`token_problem`, because the operator view strips what a
client sends and a token with spaces could never match.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from escort_robot.config import MAX_TOKEN_CHARS, MIN_TOKEN_CHARS

TOKEN_ENV = "ESCORT_OPERATOR_TOKEN"
TOKEN_FILE_ENV = "ESCORT_OPERATOR_TOKEN_FILE"
CREDENTIAL_NAME = "escort-operator-token"
_MAX_FILE_BYTES = 4096  # a token is at most 256 characters; refuse reading a large file


@dataclass(frozen=True)
class TokenSource:
    """Where the token came from (``source``, for error messages) and, read, the token."""

    source: str
    token: str | None = None
    problem: str | None = None  # set when the source exists but could not be read


def operator_token_from(environ: Mapping[str, str]) -> list[TokenSource]:
    """Every source in ``environ`` that gives a token (normally none or one)."""
    found: list[TokenSource] = []
    cred_dir = environ.get("CREDENTIALS_DIRECTORY")
    if cred_dir:
        path = Path(cred_dir) / CREDENTIAL_NAME
        if path.exists():
            found.append(_read(path, f"credential {CREDENTIAL_NAME} ({path})"))
    token_file = environ.get(TOKEN_FILE_ENV)
    if token_file:
        found.append(_read(Path(token_file), f"{TOKEN_FILE_ENV} ({token_file})"))
    if TOKEN_ENV in environ:
        found.append(TokenSource(f"environment {TOKEN_ENV}", environ[TOKEN_ENV]))
    return found


def _read(path: Path, source: str) -> TokenSource:
    try:
        with path.open("rb") as f:
            raw = f.read(_MAX_FILE_BYTES + 1)
    except OSError as exc:
        return TokenSource(source, problem=f"cannot read: {exc.strerror or exc}")
    if len(raw) > _MAX_FILE_BYTES:
        return TokenSource(source, problem=f"larger than {_MAX_FILE_BYTES} bytes: not a token")
    try:
        text = raw.decode("ascii")
    except UnicodeDecodeError:
        return TokenSource(source, problem="not ASCII text")
    if text.endswith("\r\n"):
        text = text[:-2]
    elif text.endswith("\n"):
        text = text[:-1]
    return TokenSource(source, text)


def token_problem(token: str) -> str | None:
    """Why ``token`` cannot be an operator token, or None.

    Visible ASCII only: the operator view strips the header it is given (so a token
    with spaces at either end could never match), HTTP headers carry Latin-1 at best,
    and a space in the middle is a copy-and-paste accident more often than a choice.
    """
    if not token.strip():
        return "is blank"
    if not all("!" <= ch <= "~" for ch in token):
        return "must be visible ASCII characters only: no spaces, tabs or newlines"
    if len(token) < MIN_TOKEN_CHARS:
        return f"must be at least {MIN_TOKEN_CHARS} characters (got {len(token)})"
    if len(token) > MAX_TOKEN_CHARS:  # the configuration's own check, for callers without it
        return f"must be at most {MAX_TOKEN_CHARS} characters (got {len(token)})"
    return None
