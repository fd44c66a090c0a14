"""The project's one switch for compiled kernels (numba), with a plain-Python fallback.

Import ``njit`` and ``prange`` from here, never from numba directly, so the whole project runs (slower)
where numba cannot be installed or when it is disabled:

* ``QUAD_OFFBOARD_NO_JIT=1`` in the environment (read once, at first import) disables compilation;
* if numba is not importable, the same.

Compiled kernels are cached on disk (``cache=True``) under ``~/.cache/quad-offboard/numba/<digest>``
(or ``$NUMBA_CACHE_DIR``), the digest being that of all kernel sources (see
:func:`_kernel_sources_digest`): the first run on a machine compiles (tens of seconds), later runs load.

Then ``njit`` is an identity decorator (usable as ``@njit`` and as ``@njit(cache=True, ...)``) and
``prange`` is ``range``: the kernels run as ordinary Python on the same arrays. ``JIT_AVAILABLE`` says
which path is active and :func:`jit_disabled_reason` why the compiled one is not (None when it is).
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

ENV_DISABLE = "QUAD_OFFBOARD_NO_JIT"


def _kernel_sources_digest() -> str:
    """A digest of every module that holds compiled kernels.

    numba's on-disk cache of a function is invalidated only when *its own* file changes, not when a
    kernel it calls (and inlines) from another module does: the batch loop would keep running an old
    controller step after an edit of control/fast.py. So the cache lives in a directory named by the
    digest of all kernel sources; any change to any of them starts a fresh cache.
    """
    root = Path(__file__).resolve().parent
    h = hashlib.sha1()
    for path in sorted(root.rglob("*.py")):
        try:
            text = path.read_bytes()
        except OSError:
            continue
        if b"njit" in text:
            h.update(str(path.relative_to(root)).encode())
            h.update(text)
    return h.hexdigest()[:16]


def _default_cache_dir() -> str:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "quad-offboard", "numba", _kernel_sources_digest())


# numba's default parallel backend on Linux is GNU OpenMP, which kills any process that forks after using
# it ("fork() called from a process already using GNU OpenMP"): a batch run followed by a process pool or
# a Dask local cluster. The workqueue layer is fork-safe (not thread-safe: one batch call at a time per
# process, which is how the batch runner is used).
os.environ.setdefault("NUMBA_THREADING_LAYER", "workqueue")

if "NUMBA_CACHE_DIR" not in os.environ:
    # before numba is imported: numba reads it once (a user's own NUMBA_CACHE_DIR is respected)
    os.environ["NUMBA_CACHE_DIR"] = _default_cache_dir()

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
