"""Which recordings a batch maps, and the name of each one's output folder.

``find_recordings(items)`` takes what ``app.py batch`` is given: recording folders or bags, folders of them,
or text files listing them (one path a line, relative to the file's folder; blank lines and ``#`` comments
ignored). A folder whose layout is not a recording's but that holds recordings stands for its recordings
(its sub-folders, not hidden, and ``.bag`` files, in name order); any other folder is one recording, which
fails alone if it is broken. Names are the folders' (a bag's without ``.bag``); where two share one
(``chess/seq-01`` and ``fire/seq-01``) their parent folders are prefixed until the names differ
(``chess_seq-01``, ``fire_seq-01``).
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from inference.errors import InputError
from scenes.formats.files import USER_TEXT
from scenes.formats.rosbag import is_rosbag


@dataclass(frozen=True)
class Recording:
    """One recording of a batch: ``name`` (its output folder's) and ``path`` (absolute)."""

    name: str
    path: str


def _is_recording(path: Path) -> bool:
    from scenes import detect_format

    try:
        detect_format(path)
    except InputError:
        return False
    return True


def _children(folder: Path) -> list[Path]:
    """The recordings a collection folder holds."""
    return sorted(p for p in folder.iterdir() if not p.name.startswith(".")
                  and (p.is_dir() or is_rosbag(p)))


def _list_file(path: Path) -> list[Path]:
    try:
        lines = path.read_text(encoding=USER_TEXT).splitlines()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file listing recordings (nor a .bag)") from None
    items = [line.strip() for line in lines]
    return [(path.parent / item) for item in items if item and not item.startswith("#")]


def _expand(item: Path, listed_in: Path | None = None) -> list[Path]:
    where = f" (listed in {listed_in})" if listed_in else ""
    if not item.exists():
        raise InputError(f"{item}: no such recording, folder or list file{where}")
    if is_rosbag(item):
        return [item]
    if item.is_file():
        if listed_in is not None:
            raise InputError(f"{item}: a list file inside a list file ({listed_in}); list recordings")
        return [p for listed in _list_file(item) for p in _expand(listed, item)]
    if _is_recording(item):
        return [item]
    inside = _children(item)
    return inside if any(is_rosbag(p) or _is_recording(p) for p in inside) else [item]


def unique_names(paths: Iterable[Path]) -> list[str]:
    """A distinct output-folder name for each path: its last component (a ``.bag`` without the suffix),
    with parent folders prefixed (joined by ``_``) where names would collide."""
    paths = list(paths)
    parts = [list(p.parts[:-1]) + [p.stem if p.suffix == ".bag" else p.name] for p in paths]
    depth = [1] * len(paths)
    while True:
        names = ["_".join(q[-d:]) for q, d in zip(parts, depth)]
        clash = {n for n in names if names.count(n) > 1}
        if not clash:
            return names
        grow = [i for i, n in enumerate(names) if n in clash and depth[i] < len(parts[i])]
        if not grow:
            raise InputError(f"recording {sorted(clash)[0]!r} is given twice")
        for i in grow:
            depth[i] += 1


def find_recordings(items: Iterable[str | Path]) -> list[Recording]:
    """The recordings that ``items`` (recordings, folders of them, list files) name, each once, in order."""
    paths: list[Path] = []
    for item in items:
        for p in _expand(Path(item)):
            p = p.resolve()
            if p not in paths:
                paths.append(p)
    if not paths:
        raise InputError("no recordings given")
    return [Recording(n, str(p)) for n, p in zip(unique_names(paths), paths)]
