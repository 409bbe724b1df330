"""MAVSDK's callbacks run on its own native threads: each keeps one Python thread state.

MAVSDK 4's Python binding hands ctypes callbacks to the C library, and ctypes runs each call
from a thread Python did not start between PyGILState_Ensure and PyGILState_Release. Such a
thread has no thread state of its own, so every call makes a new one and throws it away, and
CPython 3.11 maps and unmaps a frame stack for each (mmap, munmap and gettid per call: 80-130
us of CPU a call on the 2-core development VM, docs/scale.md; an agent takes ~25 a second per
vehicle, 20 of them its position). One PyGILState_Ensure more on a thread's first call,
never released, keeps its thread state for the thread's life, which is the life of its Mavsdk
instance: the Release after each call then only gives up the GIL. CPython frees the states of
threads that ended at interpreter exit.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable
from typing import Any, TypeVar

_F = TypeVar("_F", bound=Callable[..., Any])

_ensure = ctypes.pythonapi.PyGILState_Ensure
_ensure.restype = ctypes.c_int
_ensure.argtypes = []

_kept = threading.local()  # per thread state: set once that state is kept


def keep_thread_state(cb: _F) -> _F:
    """`cb` for a MAVSDK subscription or result callback: the same call, and the calling
    thread keeps its Python thread state from the first call on."""

    def call(*args: Any) -> Any:
        if not getattr(_kept, "kept", False):
            _ensure()  # the GIL is held: this only counts the state once more, so it stays
            _kept.kept = True
        return cb(*args)

    return call  # type: ignore[return-value]
