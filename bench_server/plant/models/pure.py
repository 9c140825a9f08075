"""The readable reference: a compiled function and all it calls, run as plain Python.

``uncompiled(fn)`` returns the source of the ``@njit`` function ``fn`` as an ordinary Python
function (numba's ``fn.py_func``) whose globals name the uncompiled twins of every ``@njit``
function it calls, recursively.  There is no second copy of any equation: the reference
bench executes the very code the kernel compiles, statement by statement, in the
interpreter (slow, but steppable in a debugger and free of compiler effects).
"""

from __future__ import annotations

import types
from typing import Any

from numba.core.registry import CPUDispatcher

_CACHE: dict[int, types.FunctionType] = {}


def python(fn: Any) -> Any:
    """Return the plain Python function behind ``fn`` (``fn`` itself when the JIT is off)."""
    return getattr(fn, "py_func", fn)


def uncompiled(fn: Any) -> Any:
    """Return the uncompiled twin of the numba dispatcher ``fn`` (callees uncompiled too).

    With numba's JIT switched off (``NUMBA_DISABLE_JIT=1``) every ``@njit`` function is its
    plain Python self already, and is returned as it is.
    """
    if not isinstance(fn, CPUDispatcher):
        return fn
    key = id(fn)
    if key not in _CACHE:
        py = fn.py_func
        glob = dict(py.__globals__)
        twin = types.FunctionType(py.__code__, glob, py.__name__, py.__defaults__, py.__closure__)
        twin.__doc__, twin.__qualname__ = py.__doc__, py.__qualname__
        _CACHE[key] = twin
        for name, value in py.__globals__.items():
            if isinstance(value, CPUDispatcher):
                glob[name] = uncompiled(value)
    return _CACHE[key]
