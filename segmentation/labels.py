"""Label maps: many-to-one maps from a segmentation model's classes to the material library.

A class name resolves to a material through the library's own names and aliases first (so a library of your
own can claim any name, DMS ones included), then, for a DMS class name or shortname, through the DMS table
(``segmentation.dms.DMS_MATERIALS``) where the library has the table's material. A class with no material is
dropped. ``label_map_from`` reads the ``--label-map`` argument: ``dms`` or a JSON file (``LABEL_MAP_FORMAT``).
"""
from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from inference.errors import InputError
from inference.library import MaterialLibrary, default_library
from segmentation.dms import DMS_SHORTNAMES, dms_material, dms_shortname

LABEL_MAP_FORMAT = ("a JSON list with one entry per model output class, in output order: a library material "
                    "name or alias, a DMS class name or shortname, or null for a class with no material")


@dataclass(frozen=True)
class LabelMap:
    """Model class i goes to library material ``targets[i]`` (-1: the class has no material and is dropped).

    ``class_names`` are the model's class names, ``k`` the library size."""

    targets: tuple[int, ...]
    k: int
    class_names: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.targets) != len(self.class_names):
            raise InputError(f"label map: {len(self.targets)} targets for {len(self.class_names)} class names")
        if not any(0 <= t < self.k for t in self.targets):
            raise InputError(f"label map: none of the model classes ({', '.join(self.class_names[:8])}"
                             f"{', ...' if len(self.class_names) > 8 else ''}) is a library material or alias")
        if any(not -1 <= t < self.k for t in self.targets):
            raise InputError(f"label map: targets must be -1 or library indices below {self.k}")

    @classmethod
    def from_names(cls, class_names: Sequence[str | None], library: MaterialLibrary, strict: bool = False,
                   origin: str = "label map") -> LabelMap:
        """Map each class name (a library name or alias, or a DMS class name or shortname; None: no material)
        to its material (see the module docstring). Names that are none of these are dropped, or with
        ``strict`` (names a user wrote) an ``InputError`` that lists them and says what to write, naming
        ``origin``."""
        aliases = library.alias_map()
        found = [None if n is None else material_index(n, library, aliases) for n in class_names]
        unknown = [f"{i}: {n!r}" for i, (n, t) in enumerate(zip(class_names, found)) if n is not None and t is None]
        if strict and unknown:
            raise InputError(f"{origin}: class {', '.join(unknown[:8])}{', ...' if len(unknown) > 8 else ''} "
                             f"{'is' if len(unknown) == 1 else 'are'} neither a material or alias of the library "
                             f"({', '.join(library.names)}) nor a DMS class; write one of those, or null for a "
                             f"class with no material")
        targets = tuple(-1 if t is None else t for t in found)
        return cls(targets, library.k, tuple("" if n is None else n for n in class_names))

    @property
    def n_classes(self) -> int:
        return len(self.targets)

    def matrix(self) -> np.ndarray:
        """(K, k) float32 0/1 matrix: row i has a one at the material of class i (all zeros if dropped)."""
        m = np.zeros((self.n_classes, self.k), dtype=np.float32)
        kept = np.flatnonzero(np.asarray(self.targets) >= 0)
        m[kept, np.asarray(self.targets)[kept]] = 1.0
        return m

    @property
    def is_identity(self) -> bool:
        """Whether class i is material i for every i (the model predicts the library itself)."""
        return self.targets == tuple(range(self.k))

    def apply(self, probs: np.ndarray) -> np.ndarray:
        """(..., K) class probabilities to (..., k) material probabilities summing to 1: the mass of the classes
        of each material added up and renormalised over the kept classes; uniform where (almost) all mass is
        on dropped classes."""
        if probs.shape[-1] != self.n_classes:
            raise InputError(f"label map is for {self.n_classes} classes, the model gives {probs.shape[-1]}")
        if self.is_identity:
            return probs.astype(np.float32, copy=False)
        out = probs @ self.matrix()
        total = out.sum(axis=-1, keepdims=True)
        return np.where(total > 1e-6, out / np.maximum(total, 1e-6), np.float32(1 / self.k)).astype(np.float32)


def material_index(name: str, library: MaterialLibrary, aliases: dict[str, int] | None = None) -> int | None:
    """The library index a class name resolves to: a library name or alias (also the DMS shortname of a DMS
    name), else the DMS table's material if the library has it; -1 for a DMS class with no material in the
    library; None for a name that is neither a library name nor a DMS class."""
    aliases = library.alias_map() if aliases is None else aliases
    for key in (name.lower(), dms_shortname(name).lower()):
        if key in aliases:
            return aliases[key]
    is_dms, material = dms_material(name)
    if not is_dms:
        return None
    return aliases.get(material, -1) if material is not None else -1


def dms_label_map(library: MaterialLibrary | None = None) -> LabelMap:
    """Map the 57 DMS label values onto ``library`` (the default one if None) by their shortnames: the library's
    names and aliases, then the DMS table (``segmentation.dms.DMS_MATERIALS``); classes with no library material
    (sky, glass, paper, ...) are dropped."""
    return LabelMap.from_names(DMS_SHORTNAMES, library or default_library())


def label_map_from(spec: str | Path, library: MaterialLibrary) -> LabelMap:
    """The label map that ``--label-map`` names: ``dms`` (a model whose outputs are the 57 DMS label values, in
    order) or a JSON file, ``LABEL_MAP_FORMAT``. A fault of the file is an ``InputError`` that says what to fix."""
    if str(spec).lower() == "dms":
        return dms_label_map(library)
    p = Path(spec)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows editors) is dropped
    except FileNotFoundError:
        raise InputError(f"{p}: label map file not found (a label map is 'dms' or {LABEL_MAP_FORMAT})") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read the label map file ({e.__class__.__name__})") from None
    try:
        names = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not valid JSON (line {e.lineno}: {e.msg}); a label map is {LABEL_MAP_FORMAT}") \
            from None
    if not isinstance(names, list) or not names or not all(n is None or isinstance(n, str) for n in names):
        raise InputError(f"{p}: a label map is {LABEL_MAP_FORMAT}")
    return LabelMap.from_names(names, library, strict=True, origin=str(p))
