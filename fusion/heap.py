"""Handing freed memory back to the system between a run's stages.

glibc's allocator keeps freed memory for reuse rather than returning it: after fusing the room (45 frames at
640x480, bundled ONNX models) the process held 45-120 MiB more than it used, freed by the segmenter, its
worker thread and the frames, on top of which the export then allocated. ``malloc_trim`` returns the free
pages; elsewhere than glibc nothing happens.
"""
from __future__ import annotations

import ctypes
import ctypes.util
from functools import cache


@cache
def _libc() -> ctypes.CDLL | None:
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None
    return libc if hasattr(libc, "malloc_trim") else None


def release_freed_memory() -> bool:
    """Return the C heap's free pages to the system (glibc's ``malloc_trim(0)``); whether any was returned
    (False where the allocator is not glibc's)."""
    libc = _libc()
    return bool(libc.malloc_trim(0)) if libc is not None else False
