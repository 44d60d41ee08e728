"""The material library: names, display colours, friction priors and label aliases.

A library is plain data (``MaterialLibrary``); ``library_from_dict`` checks and builds one from the JSON
structure documented in the README, ``load_library`` reads such a file, and ``default_library`` returns the
library shipped in ``inference/data/materials.json``. The measured friction figures it was fitted from live in
``inference/data/friction/`` (attribution in the README there); ``fit_part`` / ``heldout_blocks`` split them
and ``fit_friction_prior`` recomputes the fit.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np

from inference.errors import InputError

LIBRARY_VERSION = 1
_DATA = resources.files("inference") / "data"


@dataclass(frozen=True)
class FrictionPrior:
    """Prior belief about a material's friction coefficient: N(mean, std^2) fitted from ``n`` samples."""

    mean: float
    std: float
    n: int
    source: str


@dataclass(frozen=True)
class Material:
    name: str
    color: tuple[int, int, int]
    friction: FrictionPrior
    measured: bool
    aliases: tuple[str, ...] = ()


@dataclass(frozen=True)
class MaterialLibrary:
    """An ordered list of materials; a material's index is its class index everywhere in the project."""

    materials: tuple[Material, ...]
    description: str = ""
    _index: dict = field(default_factory=dict, init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._index.update({m.name: i for i, m in enumerate(self.materials)})

    def __len__(self) -> int:
        return len(self.materials)

    @property
    def k(self) -> int:
        return len(self.materials)

    @property
    def names(self) -> list[str]:
        return [m.name for m in self.materials]

    def index(self, name: str) -> int:
        try:
            return self._index[name]
        except KeyError:
            raise InputError(f"unknown material {name!r}; the library has {', '.join(self.names)}") from None

    def colors(self) -> np.ndarray:
        """(k, 3) uint8 display colours."""
        return np.array([m.color for m in self.materials], dtype=np.uint8).reshape(-1, 3)

    def prior_means(self) -> np.ndarray:
        return np.array([m.friction.mean for m in self.materials], dtype=np.float64)

    def prior_stds(self) -> np.ndarray:
        return np.array([m.friction.std for m in self.materials], dtype=np.float64)

    def prior_counts(self) -> np.ndarray:
        return np.array([m.friction.n for m in self.materials], dtype=np.float64)

    def alias_map(self) -> dict[str, int]:
        """Every alias (and every name) to the index of its material."""
        out: dict[str, int] = {}
        for i, m in enumerate(self.materials):
            for a in (m.name, *m.aliases):
                out[a.lower()] = i
        return out

    def subset(self, names: list[str]) -> "MaterialLibrary":
        return MaterialLibrary(tuple(self.materials[self.index(n)] for n in names), self.description)

    def to_dict(self) -> dict:
        return {
            "version": LIBRARY_VERSION,
            "description": self.description,
            "materials": [
                {
                    "name": m.name,
                    "color": list(m.color),
                    "friction": {"mean": m.friction.mean, "std": m.friction.std, "n": m.friction.n,
                                 "source": m.friction.source},
                    "measured": m.measured,
                    "aliases": list(m.aliases),
                }
                for m in self.materials
            ],
        }


def _material_from_dict(d: object, where: str) -> Material:
    if not isinstance(d, dict):
        raise InputError(f"{where}: expected an object with name, color, friction, measured")
    for key in ("name", "color", "friction", "measured"):
        if key not in d:
            raise InputError(f"{where}: missing field {key!r}")
    name = d["name"]
    if not isinstance(name, str) or not name.strip():
        raise InputError(f"{where}: 'name' must be a non-empty string")
    where = f"{where} ({name})"
    color = d["color"]
    if (not isinstance(color, list) or len(color) != 3
            or not all(isinstance(c, int) and not isinstance(c, bool) and 0 <= c <= 255 for c in color)):
        raise InputError(f"{where}: 'color' must be three integers 0..255")
    fr = d["friction"]
    if not isinstance(fr, dict):
        raise InputError(f"{where}: 'friction' must be an object with mean, std, n, source")
    for key in ("mean", "std", "n", "source"):
        if key not in fr:
            raise InputError(f"{where}: friction is missing field {key!r}")
    try:
        mean, std, n = float(fr["mean"]), float(fr["std"]), fr["n"]
    except (TypeError, ValueError):
        raise InputError(f"{where}: friction mean and std must be numbers") from None
    if not np.isfinite(mean) or mean < 0:
        raise InputError(f"{where}: friction mean must be a finite number >= 0, got {fr['mean']!r}")
    if not np.isfinite(std) or std <= 0:
        raise InputError(f"{where}: friction std must be a finite number > 0, got {fr['std']!r}")
    if not isinstance(n, int) or isinstance(n, bool) or n < 1:
        raise InputError(f"{where}: friction n (sample count) must be an integer >= 1, got {n!r}")
    if not isinstance(d["measured"], bool):
        raise InputError(f"{where}: 'measured' must be true or false")
    aliases = d.get("aliases", [])
    if not isinstance(aliases, list) or not all(isinstance(a, str) for a in aliases):
        raise InputError(f"{where}: 'aliases' must be a list of strings")
    return Material(name, (color[0], color[1], color[2]),
                    FrictionPrior(mean, std, n, str(fr["source"])), d["measured"], tuple(aliases))


def library_from_dict(d: object, origin: str = "library") -> MaterialLibrary:
    """Check and build a library from its JSON structure; any fault raises ``InputError`` naming ``origin``."""
    if not isinstance(d, dict) or not isinstance(d.get("materials"), list):
        raise InputError(f"{origin}: expected an object with a 'materials' list")
    if d.get("version", LIBRARY_VERSION) != LIBRARY_VERSION:
        raise InputError(f"{origin}: library version {d.get('version')!r} is not supported "
                         f"(this program reads version {LIBRARY_VERSION})")
    if not d["materials"]:
        raise InputError(f"{origin}: the 'materials' list is empty")
    if len(d["materials"]) > 254:
        raise InputError(f"{origin}: at most 254 materials (label images are 8-bit, 255 = unknown)")
    mats = tuple(_material_from_dict(m, f"{origin}: material {i}") for i, m in enumerate(d["materials"]))
    owner: dict[str, str] = {}
    for m in mats:
        if m.name.lower() in owner:
            raise InputError(f"{origin}: duplicate material name {m.name!r}")
        owner[m.name.lower()] = m.name
    for m in mats:
        for a in m.aliases:
            if owner.setdefault(a.lower(), m.name) != m.name:
                raise InputError(f"{origin}: alias {a!r} of {m.name!r} is already used by {owner[a.lower()]!r}")
    return MaterialLibrary(mats, str(d.get("description", "")))


def load_library(path: str | Path) -> MaterialLibrary:
    """Read a library JSON file (see the README for its fields)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")  # a byte-order mark (Windows editors) is dropped
    except FileNotFoundError:
        raise InputError(f"{p}: library file not found") from None
    except (OSError, UnicodeDecodeError) as e:
        raise InputError(f"{p}: cannot read library file ({e.__class__.__name__})") from None
    try:
        d = json.loads(text)
    except json.JSONDecodeError as e:
        raise InputError(f"{p}: not valid JSON (line {e.lineno}: {e.msg})") from None
    return library_from_dict(d, str(p))


def default_library() -> MaterialLibrary:
    """The shipped library: 12 measured terrain classes plus a few unmeasured materials with broad priors."""
    return library_from_dict(json.loads((_DATA / "materials.json").read_text(encoding="utf-8")),
                             "inference/data/materials.json")


def measured_samples(name: str) -> np.ndarray:
    """All shipped friction measurements of a measured class, in file order."""
    f = _DATA / "friction" / f"{name}.txt"
    if not f.is_file():
        raise InputError(f"no friction measurements are shipped for {name!r}")
    return np.loadtxt(str(f), dtype=np.float64, ndmin=1)


SPLIT_BLOCK = 60
"""Length of the alternating blocks that split each measurement file: even blocks are fitted, odd held out."""


def _block_parity(n: int) -> np.ndarray:
    return (np.arange(n) // SPLIT_BLOCK) % 2


def fit_part(samples: np.ndarray) -> np.ndarray:
    """The part of a measurement file that priors are fitted to: blocks 0, 2, 4, ... of ``SPLIT_BLOCK`` lines.

    Files are a few long drags whose level drifts, so halves would differ by more than a class's spread
    (concrete: first half 0.50, second half 0.58); alternating blocks sample the whole file for both parts.
    """
    samples = np.asarray(samples)
    return samples[_block_parity(len(samples)) == 0]


def heldout_blocks(samples: np.ndarray) -> list[np.ndarray]:
    """The held-out part for judging probes: blocks 1, 3, 5, ..., each a contiguous run of one drag."""
    samples = np.asarray(samples)
    return [samples[s:s + SPLIT_BLOCK] for s in range(SPLIT_BLOCK, len(samples), 2 * SPLIT_BLOCK)]


def heldout_samples(name: str) -> list[np.ndarray]:
    """The held-out contiguous runs of a measured class (see ``heldout_blocks``)."""
    return heldout_blocks(measured_samples(name))


def fit_friction_prior(samples: np.ndarray, source: str) -> FrictionPrior:
    """Mean, sample standard deviation and count of the fit part of one class's measurements."""
    x = fit_part(np.asarray(samples, dtype=np.float64))
    return FrictionPrior(float(np.mean(x)), float(np.std(x, ddof=1)), int(len(x)), source)
