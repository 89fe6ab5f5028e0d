"""A password in a tracking URI (`http://alice:S3CRET@host:5000`): never printed, never stored.

MLflow takes a server's credentials from MLFLOW_TRACKING_USERNAME and MLFLOW_TRACKING_PASSWORD, not from the URI.
So every command moves a URI's user info there before anything reads its config (`moved`: the command line's
`tracking.uri=...` and $MLFLOW_TRACKING_URI), and what is left is the plain URI: it is what Hydra's job files, the
run's params and config, the terminal and every message hold. `shown` writes any URI with its user info masked, for
a message about a URI that did not come through here (a journal's). The sweep's jobs inherit the environment, so they
sign in as their command did.
"""

import os
import re
from collections.abc import MutableMapping
from urllib.parse import unquote, urlsplit, urlunsplit

USERNAME, PASSWORD = "MLFLOW_TRACKING_USERNAME", "MLFLOW_TRACKING_PASSWORD"
URI_OVERRIDE = re.compile(r"^(\+{0,2}tracking\.uri=)(.*)$", re.DOTALL)  # Hydra's forms: key=, +key=, ++key=


def _user_info(uri: str) -> tuple[str, str | None, str | None]:
    """`uri` without its user info, and the user and password it held (None where absent or not a URL)."""
    try:
        parts = urlsplit(uri)
    except ValueError:
        return uri, None, None
    if not parts.scheme or "@" not in parts.netloc:
        return uri, None, None
    info, _, host = parts.netloc.rpartition("@")
    user, colon, password = info.partition(":")
    return urlunsplit(parts._replace(netloc=host)), unquote(user), unquote(password) if colon else None


def shown(uri: str) -> str:
    """`uri` as a message may show it: user info as `***`."""
    plain, user, _ = _user_info(uri)
    if user is None:
        return uri
    parts = urlsplit(plain)
    return urlunsplit(parts._replace(netloc=f"***@{parts.netloc}"))


def taken(uri: str, environ: MutableMapping[str, str] = os.environ) -> str:
    """`uri` without its user info, which goes into `environ` where MLflow reads a server's credentials."""
    plain, user, password = _user_info(uri)
    if user is not None:
        environ[USERNAME] = user
        if password is not None:
            environ[PASSWORD] = password
    return plain


def moved(args: list[str], environ: MutableMapping[str, str] = os.environ) -> list[str]:
    """A command's arguments with every `tracking.uri=` override's user info (and $MLFLOW_TRACKING_URI's) moved into
    `environ`: Hydra then writes, and the job logs, only plain URIs."""
    if environ.get("MLFLOW_TRACKING_URI"):
        environ["MLFLOW_TRACKING_URI"] = taken(environ["MLFLOW_TRACKING_URI"], environ)
    out = []
    for arg in args:
        match = URI_OVERRIDE.match(arg)
        out.append(f"{match.group(1)}{taken(match.group(2), environ)}" if match else arg)
    return out


def basic_auth(environ: MutableMapping[str, str] = os.environ) -> dict[str, str]:
    """The Authorization header MLflow's client sends with these credentials (none without a username)."""
    import base64

    if not environ.get(USERNAME):
        return {}
    token = base64.b64encode(f"{environ[USERNAME]}:{environ.get(PASSWORD, '')}".encode()).decode()
    return {"Authorization": f"Basic {token}"}
