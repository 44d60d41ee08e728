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
MEMORY_PER_MAP_GB = 4.0
"""Memory a map asks of its node by default (GiB): the built-in room (60 frames at 640x480, 1 cm voxels, 1.2 M
vertices) peaks at 2.8 GiB; coarser or smaller maps need far less, larger spaces more."""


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


def _connect(ray: Any, address: str) -> str | None:
    """Join Ray unless this process already has: ``address``, or for "auto" ``$RAY_ADDRESS``, else the
    instance ``ray start`` left on this machine if it still answers, else a new local one. Returns the
    address joined here (None: Ray was already initialised; "local": started here)."""
    if ray.is_initialized():
        return None
    if address == "auto":
        address = os.environ.get("RAY_ADDRESS") or _last_started(ray) or "local"
    if address != "local":
        _reachable(address)
    try:
        ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level="WARNING")
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise InputError(f"cannot join the Ray cluster at {address} ({e}); start it with `ray start --head` "
                         "or pass --ray auto") from None
    return address


def _last_started(ray: Any) -> str | None:
    """The address of the Ray instance last started on this machine (Ray's record of it), if it answers: a
    head that was killed leaves its record behind, and Ray would wait minutes for it."""
    try:
        from ray._private.utils import read_ray_address

        last = read_ray_address()
    except (ImportError, OSError):
        return None
    if not last:
        return None
    try:
        _reachable(last)
    except InputError:
        return None
    return last


def _reachable(address: str) -> None:
    """Refuse at once an address where nothing listens (Ray itself would retry for minutes)."""
    host, _, port = address.removeprefix("ray://").rpartition(":")
    if not port.isdigit():
        raise InputError(f"--ray {address}: expected auto, off or HOST:PORT of a running Ray head")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=5).close()
    except OSError as e:
        raise InputError(f"--ray {address}: no Ray head answers there ({e.strerror or e}); start one with "
                         f"`ray start --head --port {port}` on that machine, or pass --ray auto") from None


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
        except ray.exceptions.RayTaskError as e:
            yield name, {"status": "failed", "error": f"the task failed: {e.cause!r}"}
        except ray.exceptions.RayError as e:
            yield name, {"status": "failed", "error": f"the worker mapping it died {RETRIES + 1} times "
                         f"({type(e).__name__}; out of memory? raise --memory-per-map)"}


def _engine(address: str | None, workers: int | None, cpus: float, memory: float) -> tuple[Any, bool, dict]:
    """(the ray module or None, whether Ray was joined here, batch.json's engine entry)."""
    ray = _ray(address) if address is not None else None
    if ray is None:
        return None, False, {"kind": "sequential", "why": "Ray is not installed" if address else "--ray off"}
    joined = _connect(ray, address)
    try:
        nodes = _check_fits(ray, cpus, memory)
    except InputError:
        if joined:
            ray.shutdown()
        raise
    where = {None: "this process's", "local": "started here"}.get(joined, joined)
    return ray, joined is not None, {"kind": "ray", "ray": ray.__version__, "address": where, "nodes": len(nodes),
                         "cpus": ray.cluster_resources().get("CPU", 0), "workers": workers, "cpus_per_map": cpus,
                         "memory_per_map_gb": memory / 2**30}


def _lock(root: Path) -> Any:
    """Hold ``root/.batch.lock`` (released when this process ends, killed or not); a second batch writing
    the same folder at once raises ``InputError``."""
    import fcntl

    f = open(root / ".batch.lock", "a+")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        f.close()
        raise InputError(f"{root}: another batch is writing this folder; wait for it or pick another --out") from None
    return f


def _plan_line(n: int, todo: int, batch: Batch) -> str:
    e = batch.engine
    where = (f"on Ray {e['ray']} ({e['address']}, {e['nodes']} node{'s' * (e['nodes'] > 1)}, {e['cpus']:g} CPUs"
             + (f", at most {e['workers']} at once)" if e["workers"] else ")")) if e["kind"] == "ray" else \
        f"one after another in this process ({e['why']}" + \
        ("; pip install 'touchmap[cluster]' to map them in parallel)" if e["why"] != "--ray off" else ")")
    done = batch.counts()["skipped"]
    return f"{n} recording{'s' * (n != 1)}: {done} done before (--redo maps them again), {todo} to map {where}"


def run_batch(recordings: list[Recording], out: str | Path, options: RecordingOptions | None = None, *,
              address: str | None = "auto", workers: int | None = None, cpus: float = CPUS_PER_MAP,
              memory_gb: float = MEMORY_PER_MAP_GB, redo: bool = False,
              log: Callable[[str], None] = print) -> dict:
    """Map ``recordings`` into ``out`` (see the module's docstring); returns batch.json's content.
    ``log`` gets the plan, one progress line per recording finished and the totals."""
    options = options or RecordingOptions()
    root = output_folder(out).resolve()
    ray, joined, engine = _engine(address, workers, cpus, memory_gb * 2**30)
    try:
        (root / LOGS).mkdir(parents=True, exist_ok=True)
        lock = _lock(root)
        if redo:
            for rec in recordings:
                shutil.rmtree(root / rec.name, ignore_errors=True)
        batch = Batch(recordings, root, engine)
        todo = [r for r in recordings if r.name in batch.pending()]
        for r in todo:
            (root / LOGS / f"{r.name}.log").unlink(missing_ok=True)
        log(_plan_line(len(recordings), len(todo), batch))
        results = _on_ray(ray, todo, str(root), options, workers, cpus, memory_gb * 2**30) if ray is not None \
            else _sequential(todo, str(root), options)
        for k, (name, result) in enumerate(results, 1):
            batch.record(name, result)
            log(_progress_line(k, len(todo), name, batch))
    finally:
        if joined:
            ray.shutdown()
    lock.close()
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
