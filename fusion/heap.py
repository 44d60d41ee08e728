"""The C heap's memory between a run's frames and stages: kept for reuse while frames are fused, handed back
to the system before the export.

A frame's work allocates arrays of 0.3-5 MB many times over (images, the segmenter's planes, the band's
voxels, the kernels' scratch), in several threads. glibc's malloc serves blocks above its mmap threshold
(128 KB at first) with fresh pages from the system and trims free memory at the top of a heap above its trim
threshold (128 KB at first; both are raised as mapped blocks are freed, so they depend on what a run happened
to allocate): most of those arrays came back from the kernel page by page, zeroed on first touch. The room's
90 frames with ``onnx`` took 752-769k page faults and 2.9-3.0 s of system time in a 14-15 s command, and a
SegFormer logit plane upsampled into a new array cost 0.31 ms against 0.025 ms into a reused one.
``keep_freed_memory()`` sets the mmap threshold to glibc's largest (32 MiB) and the trim threshold to 1 GiB
(each alone did not do it: the trim threshold alone turns off the raising, 2.7 M faults; the mmap threshold
alone, 1.1 M), so that freed blocks serve the next frame's. The same command, two runs each: 404-409k faults,
1.9-2.1 s of system time, 13.3-13.8 s against 14.0-14.6 s wall; peak memory 1.82 -> 1.83 GB.

It is process-wide and stays set; ``map_sequence`` calls it.

Then, after fusing the room (45 frames at 640x480, bundled ONNX models) the process held 45-120 MiB more than
it used, freed by the segmenter, its worker thread and the frames, on top of which the export then allocated:
``release_freed_memory`` (``malloc_trim``) returns the free pages first. Elsewhere than glibc nothing happens.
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


M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3
"""glibc's ``mallopt`` parameter numbers (malloc.h)."""
MMAP_THRESHOLD = 32 << 20
"""Blocks this large or larger are still mapped apart (glibc's largest allowed threshold on 64-bit)."""
TRIM_THRESHOLD = 1 << 30
"""Free memory at the top of a heap is returned to the system once it exceeds this."""


@cache
def keep_freed_memory() -> bool:
    """Set glibc's mmap and trim thresholds (module docstring) once per process; whether they were taken
    (False where the allocator is not glibc's)."""
    libc = _libc()
    if libc is None:
        return False
    libc.mallopt.argtypes, libc.mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(libc.mallopt(M_TRIM_THRESHOLD,
                                                                                      TRIM_THRESHOLD))


def release_freed_memory() -> bool:
    """Return the C heap's free pages to the system (glibc's ``malloc_trim(0)``); whether any was returned
    (False where the allocator is not glibc's)."""
    libc = _libc()
    return bool(libc.malloc_trim(0)) if libc is not None else False
