"""Exceptions and validation helpers shared by every layer.

Every bad input raises a :class:`ConfigError` (or another :class:`DvmcError`) whose message names
the offending field and its value, e.g. ``ConfigError: sigma must be > 0, got -0.1``.
"""

from __future__ import annotations

import logging
import math
import socket
import sys
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np


class DvmcError(Exception):
    """Base class of every error dvmc raises on purpose."""


#: longest value shown in an error message (longer ones are cut in the middle)
MAX_SHOWN = 120


def short(text: str, limit: int = MAX_SHOWN) -> str:
    """``text`` on one line, at most ``limit`` characters (the middle replaced by `` … ``)."""
    s = " ".join(str(text).split())
    if len(s) <= limit:
        return s
    keep = max(limit - 3, 2)
    return s[: keep - keep // 3] + " … " + s[len(s) - keep // 3:]


def shown(value: Any, limit: int = MAX_SHOWN) -> str:
    """``repr(value)`` shortened for a message (never raises, whatever ``value`` is)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of {value.bit_length()} bits"
    try:
        text = repr(value)
    except Exception:  # noqa: BLE001 - a value whose repr fails is still named
        text = f"<{type(value).__name__}>"
    return short(text, limit)


class ConfigError(DvmcError, ValueError):
    """A parameter, config file or scenario is invalid. The message names the field and value.

    The message is one line, the value shortened to :data:`MAX_SHOWN` characters.
    """

    def __init__(self, field: str, value: Any, reason: str) -> None:
        self.field = field
        self.value = value
        self.reason = reason
        super().__init__(f"{field} {short(reason, 400)}, got {shown(value)}")

    def __reduce__(self):  # picklable across processes (Dask workers), despite 3 arguments
        return (type(self), (self.field, self.value, self.reason))


class MessageError(DvmcError, ValueError):
    """A message could not be decoded or failed validation (truncated, wrong version, NaN...)."""


def check_finite(field: str, value: Any) -> float:
    """Return ``value`` as a float, raising :class:`ConfigError` if it is not a finite number."""
    if type(value) is float and math.isfinite(value):  # the common case, cheaply
        return value
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating | np.integer):
        raise ConfigError(field, value, "must be a number")
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(field, value, "must be finite")
    return v


def check_positive(field: str, value: Any, *, allow_zero: bool = False) -> float:
    v = check_finite(field, value)
    if v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(field, value, "must be >= 0" if allow_zero else "must be > 0")
    return v


def check_int(field: str, value: Any, *, minimum: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise ConfigError(field, value, "must be an integer")
    if minimum is not None and value < minimum:
        raise ConfigError(field, value, f"must be >= {minimum}")
    return int(value)


def as_points(field: str, x: Any, *, allow_nonfinite: bool = False) -> np.ndarray:
    """Return ``x`` as a float array shaped ``(..., 3)``; raise :class:`ConfigError` otherwise."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, x, "must be an array of numbers shaped (..., 3)") from exc
    if a.ndim == 0 or a.shape[-1] != 3:
        raise ConfigError(field, getattr(a, "shape", x), "must be shaped (..., 3)")
    if not allow_nonfinite and not np.all(np.isfinite(a)):
        shown = x if a.size <= 12 else f"array with {a.size} values"
        raise ConfigError(field, shown, "must be finite")
    return a


def as_vector(field: str, x: Any, n: int) -> np.ndarray:
    """Return ``x`` as a finite float vector of length ``n``, else raise :class:`ConfigError`."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(field, x, f"must be {n} numbers") from exc
    if a.shape != (n,):
        raise ConfigError(field, x, f"must be {n} numbers")
    if not np.all(np.isfinite(a)):
        raise ConfigError(field, x, "must be finite")
    return a


def check_keys(field: str, given: Iterable[str], allowed: Iterable[str]) -> None:
    """Raise :class:`ConfigError` naming the first key of ``given`` not in ``allowed``."""
    allowed_set = set(allowed)
    for key in given:
        if key not in allowed_set:
            raise ConfigError(
                f"{field}.{key}" if field else key, key,
                f"is not a known key (known: {', '.join(sorted(allowed_set))})",
            )


def writable_dir(field: str, path: Any) -> Any:
    """Create the output folder ``path`` if needed and check that files can be written in it,
    before any work starts; a :class:`ConfigError` naming ``field`` otherwise (a file in the
    way, no permission, a read-only file system...). Returns the :class:`pathlib.Path`."""
    import os
    import tempfile
    from pathlib import Path

    p = Path(path)
    if str(path) == "" or "\x00" in str(path):
        raise ConfigError(field, str(path), "must be a folder name")
    if p.exists() and not p.is_dir():
        raise ConfigError(field, str(p), "is a file, not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".dvmc-write-check-", dir=p)
        os.close(fd)
        os.unlink(probe)
    except FileExistsError as exc:
        raise ConfigError(field, str(p), "cannot be created (a file is in the way)") from exc
    except OSError as exc:
        raise ConfigError(field, str(p), f"is not a writable folder "
                          f"({exc.strerror or type(exc).__name__})") from exc
    return p


def check_port(port: Any, host: str = "127.0.0.1", *, field: str = "--port",
               pick: bool = False) -> int:
    """``port`` as an int in 0..65535 that is free for a TCP server on ``host``, else a
    :class:`~dvmc.errors.ConfigError` naming ``field``. 0 means any free port: returned as 0
    (the server picks), or with ``pick`` as a concrete free port chosen now (for a server
    another process will start, whose address must be known before it runs)."""
    if isinstance(port, bool) or not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(field, port, "must be an integer in 0..65535")
    if port == 0 and not pick:
        return 0
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        # as the server will bind: a port only in TIME_WAIT (a closed connection) is free
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError(field, port, f"is in use on {host} ({exc.strerror})") from exc
        return int(s.getsockname()[1])


def run_command(func: Callable[[], int | None], *, verbose: bool = False) -> int:
    """Run a command-line entry point and turn what it raises into one line on stderr and an
    exit status, never a traceback: a :class:`DvmcError` (bad input, a refused run) → 2, a
    nesting too deep for the parsers → 2, Ctrl-C → 130, an OS error → 1, anything else (a
    bug) → 1 with the exception's type (``verbose``: the traceback is logged too). Logging is
    set up first (INFO with ``verbose``, else WARNING)."""
    log = logging.getLogger("dvmc")
    logging.basicConfig(level=logging.INFO if verbose else logging.WARNING,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        return int(func() or 0)
    except DvmcError as exc:
        print(f"dvmc: error: {short(str(exc), 500)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # pragma: no cover
        print("dvmc: interrupted", file=sys.stderr)
        return 130
    except RecursionError:  # pragma: no cover - a malformed input no check caught
        print("dvmc: error: input nested too deeply", file=sys.stderr)
        return 2
    except OSError as exc:
        if verbose:
            log.exception("I/O error")
        print(f"dvmc: error: {short(str(exc), 500)}", file=sys.stderr)
        return 1
    except Exception as exc:  # noqa: BLE001 - one line, not a traceback (dvmc -v shows it)
        if verbose:
            log.exception("internal error")
        print(f"dvmc: internal error: {type(exc).__name__}: {short(str(exc), 300)} (run "
              "with dvmc -v for the traceback; please report it)", file=sys.stderr)
        return 1
