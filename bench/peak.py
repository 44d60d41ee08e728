"""Run a Python script as its command line would, then write its peak resident memory (kB) to a file.

``python -m bench.peak OUT SCRIPT ARGS...``. The peak is the process's own ``VmHWM`` (``/proc/self/status``),
the high-water mark of its address space since ``execve``. A child's ``ru_maxrss`` (``os.wait4``) is not: Linux
carries into it the resident size of the process it was forked from, so a command started by a bench process
holding 2.6 GiB reported 2.6 GiB whatever it used. Where ``/proc`` is missing, ``ru_maxrss`` is written.
"""
from __future__ import annotations

import resource
import runpy
import sys
from pathlib import Path


def peak_kib() -> int:
    """This process's peak resident memory in kB."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def main() -> None:
    out, script = Path(sys.argv[1]), sys.argv[2]
    sys.argv = sys.argv[2:]
    try:
        runpy.run_path(script, run_name="__main__")
    finally:
        out.write_text(f"{peak_kib()}\n")


if __name__ == "__main__":
    main()
