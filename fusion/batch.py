"""Many recordings, one map each: a collection mapped on a Ray cluster, or one after another without Ray.

``run_batch(recordings, out, options)`` maps every recording (``fusion.collection.find_recordings``) as
``app.py process`` would (``fusion.recording.map_recording``) into ``out/<name>/``, and keeps
``out/batch.json`` up to date: per recording its status (``done``, ``failed``, ``skipped``: done by an
earlier run, ``pending``), frames used and skipped, fps, seconds, attempts, the frame a retry resumed at,
the node and its ``error`` line. Each map's report lines go to ``out/logs/<name>.log``.

Where it runs: Ray (the ``[cluster]`` extra; imported here only, on first use) schedules one task per
recording, each asking for ``cpus`` CPUs and ``memory`` bytes, so that a node never runs more maps than its
memory holds; ``workers`` caps the maps in flight. ``address="auto"`` joins the local Ray instance or starts
one, another address joins that cluster, ``None`` (or Ray not installed) maps in this process, one after
another.

Results travel as files on shared storage: every task writes its map into ``out/<name>/`` itself, and its
checkpoints too, so the recordings and ``out`` must be at the same path on every node (NFS or the like); a
task on a node that cannot see ``out`` fails with an error line saying so. Faults: bad input fails that
recording alone; a worker that dies (killed, out of memory) is retried by Ray up to ``RETRIES`` times and the
retry resumes from the map's last checkpoint, giving the same map as an uninterrupted run; a later run skips
recordings whose ``summary.json`` exists (``redo`` maps them again).
"""
from __future__ import annotations

import json
import os
import shutil
import socket
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from inference.errors import InputError
from fusion.collection import Recording
from fusion.recording import RecordingOptions, map_recording, output_folder
from scenes.formats.files import atomic_write_json

BATCH_FILE = "batch.json"
LOGS = "logs"
RETRIES = 3
"""How many times Ray runs a map again after its worker died."""
CPUS_PER_MAP = 1.0
MEMORY_PER_MAP_GB = 2.0
"""Memory a map asks of its node by default (GiB): a 640x480 recording of a room at 1 cm peaks near 1.5 GiB."""


def map_one(rec: Recording, out: str, options: RecordingOptions) -> dict:
    """Map one recording into ``out/<name>/`` (resuming from a checkpoint there), logging to
    ``out/logs/<name>.log``; returns its batch.json entry. Any fault of the recording is its ``error``."""
    from fusion.checkpoint import resume_frame

    root, started = Path(out), time.perf_counter()
    folder, log_path = root / rec.name, root / LOGS / f"{rec.name}.log"
    entry: dict[str, Any] = {"node": socket.gethostname(), "pid": os.getpid()}
    if not (root / BATCH_FILE).is_file():
        return dict(entry, status="failed", error=f"{root}: not visible from node {entry['node']}; the batch "
                    "needs --out (and the recordings) on storage every node shares, at the same path")
    with open(log_path, "a", encoding="utf-8") as log:
        def line(text: str) -> None:
            log.write(text + "\n")
            log.flush()

        attempt = 1 + sum(1 for t in log_path.read_text(encoding="utf-8").splitlines() if t.startswith("attempt "))
        line(f"attempt {attempt} on {entry['node']}, pid {entry['pid']}")
        entry["attempts"] = attempt
        try:
            if not Path(rec.path).exists():
                raise InputError(f"{rec.path}: not found on node {entry['node']} (the recordings must be on "
                                 "storage every node shares, at the same path)")
            resumed = resume_frame(folder) if (folder / "checkpoint.json").is_file() else None
            summary = map_recording(rec.path, folder, options, resume=resumed is not None, log=line, warn=line)
        except InputError as e:
            line(f"error: {e}")
            return dict(entry, status="failed", error=str(e), seconds=round(time.perf_counter() - started, 2))
        except Exception as e:  # noqa: BLE001 - a fault of this recording must not end the others
            line(traceback.format_exc())
            return dict(entry, status="failed", error=f"{type(e).__name__}: {e}",
                        seconds=round(time.perf_counter() - started, 2))
    return dict(entry, status="done", resumed_from=resumed, seconds=round(time.perf_counter() - started, 2),
                **_frames(summary))


def _frames(summary: dict) -> dict:
    f = summary["frames"]
    return {"frames_used": f["used"], "frames_skipped": len(f["skipped"]), "fps": summary["fps"]}


class Batch:
    """The batch.json of a run: one entry per recording, rewritten atomically as results come in."""

    def __init__(self, recordings: list[Recording], out: Path, engine: dict) -> None:
        self.path, self.started = out / BATCH_FILE, time.perf_counter()
        old = _previous(self.path)
        self.entries = {r.name: {"name": r.name, "input": r.path, "status": "pending"} for r in recordings}
        for r in recordings:
            summary = out / r.name / "summary.json"
            if summary.is_file():
                earlier = {k: v for k, v in old.get(r.name, {}).items() if k in ("seconds", "attempts", "node")}
                self.entries[r.name].update(earlier, status="skipped", **_frames(json.loads(summary.read_text())))
        self.engine = engine
        self.write()

    def pending(self) -> list[str]:
        return [n for n, e in self.entries.items() if e["status"] == "pending"]

    def counts(self) -> dict[str, int]:
        statuses = [e["status"] for e in self.entries.values()]
        return {s: statuses.count(s) for s in ("done", "failed", "skipped", "pending")}

    def record(self, name: str, result: dict) -> None:
        self.entries[name].update(result)
        self.write()

    def write(self) -> None:
        atomic_write_json(self.path, {"engine": self.engine, "results": "shared storage: each map's files in "
                                      "<out>/<name>/, its log in <out>/logs/<name>.log",
                                      "counts": self.counts(), "wall_s": round(time.perf_counter() - self.started, 2),
                                      "recordings": list(self.entries.values())})


def _previous(path: Path) -> dict[str, dict]:
    try:
        return {e["name"]: e for e in json.loads(path.read_text())["recordings"]}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _sequential(recordings: list[Recording], out: str, options: RecordingOptions) -> Iterator[tuple[str, dict]]:
    for rec in recordings:
        yield rec.name, map_one(rec, out, options)


def _ray(address: str | None) -> Any:
    """The ``ray`` module, or None when it is not installed and ``address`` is "auto"."""
    try:
        import ray
    except ImportError:
        if address != "auto":
            raise InputError(f"--ray {address} needs Ray: pip install 'touchmap[cluster]'") from None
        return None
    return ray


def _connect(ray: Any, address: str) -> bool:
    """Join (or for "auto" start) Ray unless this process already has; whether it was joined here."""
    if ray.is_initialized():
        return False
    try:
        ray.init(address=None if address == "auto" else address, include_dashboard=False, log_to_driver=False,
                 logging_level="WARNING")
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise InputError(f"cannot join the Ray cluster at {address} ({e}); start it with `ray start --head` "
                         "or pass --ray auto") from None
    return True


def _check_fits(ray: Any, cpus: float, memory: float) -> list[dict]:
    """The cluster's alive nodes; a request that no node can meet raises ``InputError`` (Ray would wait
    forever)."""
    nodes = [n for n in ray.nodes() if n.get("Alive")]
    res = [n.get("Resources", {}) for n in nodes]
    if not any(r.get("CPU", 0) >= cpus and r.get("memory", 0) >= memory for r in res):
        most = max((r.get("memory", 0) for r in res), default=0) / 2**30
        raise InputError(f"no node of the Ray cluster has {cpus:g} CPUs and {memory / 2**30:.1f} GiB for one map "
                         f"(the most memory a node offers Ray is {most:.1f} GiB); lower --cpus-per-map or "
                         "--memory-per-map")
    return nodes


def _on_ray(ray: Any, recordings: list[Recording], out: str, options: RecordingOptions, workers: int | None,
            cpus: float, memory: float) -> Iterator[tuple[str, dict]]:
    task = ray.remote(map_one).options(num_cpus=cpus, memory=int(memory), max_retries=RETRIES)
    waiting, running = list(recordings), {}
    while waiting or running:
        while waiting and (workers is None or len(running) < workers):
            rec = waiting.pop(0)
            running[task.remote(rec, out, options)] = rec.name
        ready, _ = ray.wait(list(running), num_returns=1)
        name = running.pop(ready[0])
        try:
            yield name, ray.get(ready[0])
        except ray.exceptions.RayError as e:
            yield name, {"status": "failed", "error": f"the worker mapping it died {RETRIES + 1} times "
                         f"({type(e).__name__}; out of memory? raise --memory-per-map)"}


def run_batch(recordings: list[Recording], out: str | Path, options: RecordingOptions | None = None, *,
              address: str | None = "auto", workers: int | None = None, cpus: float = CPUS_PER_MAP,
              memory_gb: float = MEMORY_PER_MAP_GB, redo: bool = False,
              log: Callable[[str], None] = print) -> dict:
    """Map ``recordings`` into ``out`` (see the module's docstring); returns batch.json's content.
    ``log`` gets the engine line and one progress line per recording finished."""
    options = options or RecordingOptions()
    root = output_folder(out).resolve()
    root.mkdir(exist_ok=True)
    (root / LOGS).mkdir(exist_ok=True)
    if redo:
        for rec in recordings:
            shutil.rmtree(root / rec.name, ignore_errors=True)
    ray = _ray(address) if address is not None else None
    joined, engine = False, {"kind": "sequential", "why": "Ray is not installed" if address else "--ray off"}
    try:
        if ray is not None:
            joined = _connect(ray, address)
            nodes = _check_fits(ray, cpus, memory_gb * 2**30)
            engine = {"kind": "ray", "ray": ray.__version__, "address": address, "nodes": len(nodes),
                      "cpus": ray.cluster_resources().get("CPU", 0), "workers": workers, "cpus_per_map": cpus,
                      "memory_per_map_gb": memory_gb}
        batch = Batch(recordings, root, engine)
        todo = [r for r in recordings if r.name in batch.pending()]
        for r in todo:
            (root / LOGS / f"{r.name}.log").unlink(missing_ok=True)
        c = batch.counts()
        log(f"{len(recordings)} recordings: {c['skipped']} done before (--redo maps them again), {len(todo)} to map "
            + (f"on Ray {ray.__version__} ({len(nodes)} node{'s' * (len(nodes) > 1)}, {engine['cpus']:g} CPUs"
               f"{f', at most {workers} at once' if workers else ''})" if ray is not None else
               f"one after another in this process ({engine['why']}"
               + ("; pip install 'touchmap[cluster]' to map them in parallel)" if address else ")")))
        results = _on_ray(ray, todo, str(root), options, workers, cpus, memory_gb * 2**30) if ray is not None \
            else _sequential(todo, str(root), options)
        for k, (name, result) in enumerate(results, 1):
            batch.record(name, result)
            log(_progress_line(k, len(todo), name, batch))
    finally:
        if joined:
            ray.shutdown()
    c = batch.counts()
    log(f"{c['done']} mapped, {c['skipped']} skipped (done before), {c['failed']} failed in "
        f"{time.perf_counter() - batch.started:.1f} s; {batch.path}")
    return json.loads(batch.path.read_text())


def _progress_line(k: int, n: int, name: str, batch: Batch) -> str:
    e, elapsed = batch.entries[name], time.perf_counter() - batch.started
    what = (f"done, {e['frames_used']} frames used, {e['frames_skipped']} skipped, {e['fps']:g} fps"
            + (f", resumed at frame {e['resumed_from']}" if e.get("resumed_from") is not None else "")
            if e["status"] == "done" else f"failed: {e['error']}")
    return f"[{k}/{n}] {name}: {what}, {e.get('seconds', 0):.1f} s ({elapsed:.0f} s elapsed, " \
           f"~{elapsed / k * (n - k):.0f} s left)"
