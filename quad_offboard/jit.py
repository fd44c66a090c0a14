"""The project's one switch for compiled kernels (numba), with a plain-Python fallback.

Import ``njit`` and ``prange`` from here, never from numba directly, so the whole project runs (slower)
where numba cannot be installed or when it is disabled:

* ``QUAD_OFFBOARD_NO_JIT=1`` in the environment (read once, at first import) disables compilation;
* if numba is not importable, the same.

Then ``njit`` is an identity decorator (usable as ``@njit`` and as ``@njit(cache=True, ...)``) and
``prange`` is ``range``: the kernels run as ordinary Python on the same arrays. ``JIT_AVAILABLE`` says
which path is active and :func:`jit_disabled_reason` why the compiled one is not (None when it is).
"""

from __future__ import annotations

import os
from collections.abc import Callable
from typing import Any

ENV_DISABLE = "QUAD_OFFBOARD_NO_JIT"

_reason: str | None = None
if os.environ.get(ENV_DISABLE, "").strip().lower() not in ("", "0", "false", "no"):
    _reason = f"disabled by {ENV_DISABLE}={os.environ[ENV_DISABLE]}"
else:
    try:
        import numba as _numba
    except Exception as exc:  # ImportError, or a broken install (llvmlite mismatch) -- either way: plain path
        _reason = f"numba not importable ({type(exc).__name__}: {exc})"

#: True when kernels decorated with :func:`njit` are compiled by numba.
JIT_AVAILABLE: bool = _reason is None


def jit_disabled_reason() -> str | None:
    """Why the compiled path is off (None when numba compiles the kernels)."""
    return _reason


if JIT_AVAILABLE:
    njit = _numba.njit
    prange = _numba.prange
else:

    def njit(*args: Any, **kwargs: Any) -> Any:
        """Identity stand-in for ``numba.njit``: ``@njit`` and ``@njit(cache=True, ...)`` both work."""
        if len(args) == 1 and callable(args[0]) and not kwargs:
            return args[0]

        def decorate(fn: Callable) -> Callable:
            return fn

        return decorate

    prange = range

__all__ = ["ENV_DISABLE", "JIT_AVAILABLE", "jit_disabled_reason", "njit", "prange"]
