"""Environment variables read by the native libraries at start-up (numba), checked before numba
is imported: numba turns a bad ``NUMBA_NUM_THREADS`` into a traceback at import (``0``, ``-3``)
or into a multi-line warning and its own default (``abc``), and a bad ``NUMBA_THREADING_LAYER``
into an error at the first parallel kernel.

:func:`environment_error` returns the first problem as one line naming the variable, its value
and the valid range. ``powdershear`` calls :func:`quarantine` when it is imported (before any
package imports numba): a bad variable is taken out of ``os.environ`` so that numba starts with
its defaults, and the command line (:func:`powdershear.cli.cli_main`) refuses to run with the
message and exit status 2. Library use gets the message as a :class:`RuntimeWarning`.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

__all__ = ["THREADS_MAX", "THREADING_LAYERS", "environment_error", "quarantine", "pending_error"]

#: the largest thread count accepted (numba itself takes any positive integer)
THREADS_MAX = 4096
#: the values of NUMBA_THREADING_LAYER numba knows
THREADING_LAYERS = ("default", "safe", "forksafe", "threadsafe", "tbb", "omp", "workqueue")

_PENDING: list[str] = []


def environment_error(env: Mapping[str, str] | None = None) -> str | None:
    """One line describing the first bad start-up variable in ``env`` (default ``os.environ``),
    or None."""
    bad = _first_bad(os.environ if env is None else env)
    return bad[1] if bad else None


def _first_bad(env: Mapping[str, str]) -> tuple[str, str] | None:
    """(variable, message) of the first bad start-up variable, or None."""
    v = env.get("NUMBA_NUM_THREADS")
    if v is not None and v.strip() != "":
        try:
            n = int(v.strip())
        except ValueError:
            n = None
        if n is None or not 1 <= n <= THREADS_MAX:
            return "NUMBA_NUM_THREADS", (f"environment variable NUMBA_NUM_THREADS: got {v!r}; valid: "
                                         f"an integer in [1, {THREADS_MAX}] (or unset)")
    v = env.get("NUMBA_THREADING_LAYER")
    if v is not None and v.strip() != "" and v.strip().lower() not in THREADING_LAYERS:
        return "NUMBA_THREADING_LAYER", (f"environment variable NUMBA_THREADING_LAYER: got {v!r}; "
                                         "valid: one of " + ", ".join(THREADING_LAYERS)
                                         + " (or unset)")
    return None


def quarantine() -> None:
    """Take bad start-up variables out of ``os.environ`` (numba then starts with its defaults) and
    keep the message for :func:`pending_error`; warn unless a command line will report it."""
    import sys

    for _ in range(2):  # each variable at most once
        bad = _first_bad(os.environ)
        if bad is None:
            break
        name, msg = bad
        os.environ.pop(name, None)
        _PENDING.append(msg)
        argv = list(getattr(sys, "orig_argv", []))
        cli = "-m" in argv and argv[argv.index("-m") + 1:argv.index("-m") + 2] in (
            ["md"], ["langevin"], ["kramers"], ["powdershear"])
        # the console script (pyproject.toml) runs as python .../bin/powdershear
        cli = cli or (len(argv) > 1 and os.path.basename(argv[1]) == "powdershear")
        if not cli:
            import warnings

            warnings.warn(msg + "; numba's default is used", RuntimeWarning, stacklevel=3)


def pending_error() -> str | None:
    """The message of the first bad variable :func:`quarantine` took out, or None."""
    return _PENDING[0] if _PENDING else None
