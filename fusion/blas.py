"""OpenBLAS kept to one thread while a run's stages share the cores.

numpy hands its matrix products to OpenBLAS, which splits even a (32768, 15) by (15,) product of the point
query over every core; its idle workers then spin for a while before they sleep. The pipeline's products are
small (k classes, 3x3 rotations, 32 mask coefficients) and its stages already run side by side (a frame's
decode and segmentation beside the fusion of the one before; map.npz, the picture and the PLYs beside the
mesh), so the spinning only took the other core from them: the room mesh's point query used 1.9 CPU seconds in
0.96 s, 0.9 s with one thread. Measured on the room (45 frames at 640x480, ``--segmenter labels``, 2 cores,
two runs each interleaved): fusion 4.8-5.0 -> 3.9 s, export 4.3-5.0 -> 3.7-4.1 s.

``SemanticMap.integrate``, ``map_sequence``'s frame loop and ``write_outputs`` run inside it (a map fused
frame by frame through ``integrate``, 40 room frames with labels: 106-119 -> 70-78 ms a frame).

``one_blas_thread()`` sets OpenBLAS's thread count to one for a block and restores it when the last block
open in the process ends (two maps made in two threads leave the user's count as it was). It finds the
OpenBLAS builds loaded in the process (numpy's, OpenCV's) through ``/proc/self/maps``; where there is none
(another BLAS, another system) it does nothing.
"""
from __future__ import annotations

import ctypes
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cache
from pathlib import Path

SYMBOLS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
           ("openblas_get_num_threads64_", "openblas_set_num_threads64_"),
           ("openblas_get_num_threads", "openblas_set_num_threads"))
"""(get, set) thread-count functions of OpenBLAS builds: numpy's scipy-openblas (64-bit ints), OpenBLAS built
with a 64-bit suffix, plain OpenBLAS."""


def _loaded_openblas() -> list[str]:
    """Paths of the OpenBLAS libraries mapped into this process (none where /proc is missing)."""
    try:
        lines = Path("/proc/self/maps").read_text().splitlines()
    except OSError:
        return []
    paths = {line.split(maxsplit=5)[-1] for line in lines if "openblas" in line.rsplit("/", 1)[-1].lower()}
    return sorted(p for p in paths if p.startswith("/"))


@cache
def _controls() -> tuple[tuple, ...]:
    """(get, set) ctypes functions of each OpenBLAS loaded now (numpy is imported before this runs)."""
    out = []
    for path in _loaded_openblas():
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get, put in SYMBOLS:
            if hasattr(lib, get) and hasattr(lib, put):
                getter, setter = getattr(lib, get), getattr(lib, put)
                getter.restype, setter.restype, setter.argtypes = ctypes.c_int, None, [ctypes.c_int]
                out.append((getter, setter))
                break
    return tuple(out)


def blas_threads() -> list[int]:
    """The thread count of each OpenBLAS loaded (empty where none is found)."""
    return [get() for get, _ in _controls()]


_lock = threading.Lock()
_held: list = [0, []]
"""Blocks inside ``one_blas_thread`` now (in any thread) and the counts to restore when the last one ends."""


@contextmanager
def one_blas_thread() -> Iterator[None]:
    """Within the block every OpenBLAS loaded uses one thread; their counts are restored when the last block
    open in the process ends (blocks nest and may run in several threads at once)."""
    controls = _controls()
    with _lock:
        if _held[0] == 0:
            _held[1] = [get() for get, _ in controls]
            for _, put in controls:
                put(1)
        _held[0] += 1
    try:
        yield
    finally:
        with _lock:
            _held[0] -= 1
            if _held[0] == 0:
                for (_, put), n in zip(controls, _held[1]):
                    put(n)
