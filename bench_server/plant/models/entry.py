"""Call a compiled model function from Python without numba's per-call type dispatch."""

from __future__ import annotations

from typing import Any

from numba import typeof
from numba.core.registry import CPUDispatcher


def entry(fn: Any, *args: Any) -> Any:
    """Return the compiled overload of ``fn`` for the types of ``args``, to call directly.

    Numba types every argument of every call (hundreds of nanoseconds for a few arrays);
    when the types never change (a component's own arrays) the overload is looked up once.
    An uncompiled ``fn`` (the reference) is returned as it is.
    """
    if not isinstance(fn, CPUDispatcher):
        return fn
    sig = tuple(typeof(a) for a in args)  # type: ignore[no-untyped-call]
    fn.compile(sig)
    return fn.overloads[sig].entry_point  # type: ignore[attr-defined]
