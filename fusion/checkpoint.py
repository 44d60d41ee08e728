"""Checkpoints of a ``MapRun`` in progress, so that a killed run resumes to the same map.

A checkpoint is three files in the folder: ``checkpoint-NNNNNN.npz`` (the map, ``fusion.store``),
``checkpoint-NNNNNN-truth.npz`` (the ground-truth views kept so far) and ``checkpoint.json`` (the loop's
state, naming the two by their frame tag), each written atomically, the state last, then the previous
checkpoint's files removed: a kill at any point leaves a state whose files are complete and consistent.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from inference.errors import InputError
from fusion.store import load_map, save_map
from scenes.formats.files import atomic_write, remove_stale_temporaries

if TYPE_CHECKING:
    from fusion.pipeline import MapRun

STATE = "checkpoint.json"


def save_checkpoint(run: "MapRun", folder: Path) -> None:
    """Write ``run``'s map, truth views and state into ``folder`` (created if missing)."""
    folder.mkdir(exist_ok=True)
    tag = f"{run.next_frame:06d}"
    save_map(run.map, folder / f"checkpoint-{tag}.npz", exact=True)
    truth = {}
    t = run.truth
    for j, (T, d, lab, ins) in enumerate(zip(t.poses, t.depths, t.labels, t.instances)):
        truth[f"pose_{j}"], truth[f"depth_{j}"], truth[f"labels_{j}"] = T, d, lab
        if ins is not None:
            truth[f"instances_{j}"] = ins
    atomic_write(folder / f"checkpoint-{tag}-truth.npz", lambda f: np.savez(f, **truth))
    state = {"next_frame": run.next_frame, "used": run.used, "skipped": run.skipped, "warnings": run.warnings,
             "trajectory": {str(k): v.tolist() for k, v in run.trajectory.items()},
             "seconds": run.seconds, "frames": len(run.sequence.frames), "truth_views": len(t), "tag": tag}
    atomic_write(folder / STATE, lambda f: f.write(json.dumps(state).encode()))
    clear_checkpoint(folder, keep=tag)


def _state(folder: Path) -> dict:
    path = folder / STATE
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: no checkpoint to resume from (run without --resume)") from None
    except ValueError:
        raise InputError(f"{path}: not a checkpoint written by this program") from None


def resume_frame(folder: Path) -> int:
    """The frame a run resumed from the checkpoint in ``folder`` continues at."""
    state = _state(folder)  # its InputError (no checkpoint, not JSON) says what is wrong as it is
    try:
        return int(state["next_frame"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{folder / STATE}: not a checkpoint written by this program") from None


def load_checkpoint(run: "MapRun", folder: Path) -> None:
    """Put the checkpoint in ``folder`` into ``run`` (map, truth views, frames, trajectory, timings)."""
    path = folder / STATE
    state = _state(folder)
    try:
        n_views = int(state["truth_views"])
        tag = str(state["tag"])
        next_frame = int(state["next_frame"])
        used, skipped, traj = state["used"], state["skipped"], state["trajectory"]
        seconds = state["seconds"]
        frames = int(state["frames"])
    except (ValueError, KeyError, TypeError):
        raise InputError(f"{path}: not a checkpoint written by this program") from None
    if frames != len(run.sequence.frames):
        raise InputError(f"{path}: the checkpoint is for a sequence of {frames} frames, this one has "
                         f"{len(run.sequence.frames)}")
    run.map = load_map(folder / f"checkpoint-{tag}.npz", str(run.map.device))
    truth = folder / f"checkpoint-{tag}-truth.npz"
    try:
        with np.load(truth, allow_pickle=False) as z:
            for j in range(n_views):
                run.truth.poses.append(z[f"pose_{j}"])
                run.truth.depths.append(z[f"depth_{j}"])
                run.truth.labels.append(z[f"labels_{j}"])
                run.truth.instances.append(z[f"instances_{j}"] if f"instances_{j}" in z else None)
    except (OSError, ValueError, KeyError) as e:
        raise InputError(f"{truth}: unreadable checkpoint ({e.__class__.__name__})") from None
    run.next_frame = next_frame
    run.used, run.skipped, run.seconds = list(used), list(skipped), dict(seconds)
    run.warnings = list(state.get("warnings", []))
    run.trajectory = {int(k): np.array(v) for k, v in traj.items()}


def clear_checkpoint(folder: Path, keep: str | None = None) -> None:
    """Remove checkpoint files (all, or all but those of checkpoint ``keep``), and those a killed run was
    writing."""
    remove_stale_temporaries(folder, "checkpoint*")
    for p in folder.glob("checkpoint*"):
        if keep is None or (p.name != STATE and not p.name.startswith(f"checkpoint-{keep}")):
            p.unlink(missing_ok=True)
