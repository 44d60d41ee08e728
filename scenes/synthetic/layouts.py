"""The named scenes and the seeded random scene generator.

Named scenes (world z up, floor top at z = 0, metres), each with a default hand-held trajectory:

- ``cone``: a traffic cone of hard rubber that looks like concrete, on a carpet floor, beside a real
  concrete block and a plywood crate (seed paper Fig. 2).
- ``board``: a wooden board that looks like stone lying on grass, beside a real rock and a concrete paver
  (seed paper Fig. 1).
- ``ice``: an ice patch that looks like the polished flooring it lies on (its tiles line up with the
  floor's), with a carpet mat and a wooden crate: the case where a walking robot slips.
- ``room``: a 4 x 4 x 2.5 m room of many materials and objects (one camouflaged: a foam mat that looks like
  carpet) for benchmarks and camera tracking, with a walk-through loop.

The named layouts fit a 2.2 m square (the room excepted) so a 1 cm voxel grid stays small.
``random_scene(seed)`` draws floors, walls, objects, materials, light and an orbit from its own generator;
its continuous random sizes and positions never reproduce a named layout.
"""
from __future__ import annotations

import zlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from inference.library import default_library
from scenes.synthetic.meshes import TriMesh, blob, box, frustum, lumpy_rock, merge, prism
from scenes.synthetic.scene import Lighting, SceneObject
from scenes.synthetic.trajectory import hand_held, orbit, walk_through

@dataclass(frozen=True)
class Layout:
    """Objects, light and a default trajectory ``trajectory(n_frames, seed) -> (n, 4, 4)``."""

    name: str
    objects: list[SceneObject]
    trajectory: Callable[[int, int], np.ndarray]
    default_frames: int
    lighting: Lighting = field(default_factory=Lighting)


def _pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, yaw_deg: float = 0.0) -> np.ndarray:
    a = np.radians(yaw_deg)
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:3, 3] = (x, y, z)
    return T


def _floor(material: str, size_x: float, size_y: float, offset: tuple[float, float] = (0.0, 0.0)) -> SceneObject:
    """A 2 cm slab whose top is the plane z = 0."""
    return SceneObject("floor", box(size_x, size_y, 0.02), material, _pose(z=-0.02), texture_offset=offset)


def _lifted(mesh: TriMesh, z: float) -> TriMesh:
    return mesh.transformed(_pose(z=z))


def _orbit_path(radius: float, height: float, start_deg: float, sweep_deg: float,
                target_z: float) -> Callable[[int, int], np.ndarray]:
    def path(n: int, seed: int) -> np.ndarray:
        poses = orbit(np.zeros(3), radius, height, n, start=np.radians(start_deg), sweep=np.radians(sweep_deg),
                      target=np.array([0.0, 0.0, target_z]))
        return hand_held(poses, seed)
    return path


def _layout_rng(name: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(name.encode("utf-8")))


def _traffic_cone() -> TriMesh:
    """A 53 cm traffic cone: a 36 cm square base 3 cm thick under a tapering body."""
    return merge([box(0.36, 0.36, 0.03), _lifted(frustum(0.14, 0.025, 0.5), 0.03)])


def cone_layout() -> Layout:
    """The ``cone`` scene (see the module docstring)."""
    return Layout("cone", [
        _floor("carpet", 2.2, 2.2),
        SceneObject("traffic cone", _traffic_cone(), "hard_rubber", _pose(0.1, 0.05, yaw_deg=15),
                    looks_like="concrete", texture_offset=(0.3, 0.7)),
        SceneObject("concrete block", box(0.4, 0.25, 0.2), "concrete", _pose(-0.55, 0.4, yaw_deg=30),
                    texture_offset=(1.1, 0.2)),
        SceneObject("plywood crate", box(0.35, 0.35, 0.35), "plywood", _pose(0.5, -0.5, yaw_deg=-10)),
    ], _orbit_path(1.5, 1.1, -100, 240, 0.15), 40)


def board_layout() -> Layout:
    """The ``board`` scene (see the module docstring)."""
    rng = _layout_rng("board")
    return Layout("board", [
        _floor("grass", 2.2, 2.2),
        SceneObject("wooden board", box(1.0, 0.25, 0.03), "wood", _pose(0.0, 0.1, yaw_deg=20),
                    looks_like="rocks", texture_offset=(0.5, 0.9)),
        SceneObject("rock", lumpy_rock(0.2, 0.2, rng), "rocks", _pose(-0.5, -0.45)),
        SceneObject("concrete paver", box(0.5, 0.5, 0.05), "concrete", _pose(0.55, -0.4, yaw_deg=10)),
    ], _orbit_path(1.4, 1.0, -120, 240, 0.05), 40)


def ice_layout() -> Layout:
    """The ``ice`` scene (see the module docstring)."""
    rng = _layout_rng("ice")
    floor_offset = (0.4, 1.3)
    x0, y0 = 0.05, 0.0
    return Layout("ice", [
        _floor("flooring", 2.2, 2.2, floor_offset),
        SceneObject("ice patch", prism(blob(0.35, rng), 0.006), "ice", _pose(x0, y0), looks_like="flooring",
                    texture_offset=(floor_offset[0] + x0, floor_offset[1] + y0)),
        SceneObject("carpet mat", box(0.8, 0.5, 0.01), "carpet", _pose(-0.45, 0.6, yaw_deg=5)),
        SceneObject("wooden crate", box(0.3, 0.3, 0.4), "wood", _pose(0.6, -0.5, yaw_deg=25)),
    ], _orbit_path(1.4, 1.2, -90, 240, 0.0), 40)


def _walls(half: float | tuple[float, float], height: float, material: str | dict[str, str],
           sides: tuple[str, ...]) -> list[SceneObject]:
    """Walls 10 cm thick just outside a floor spanning [-hx, hx] x [-hy, hy] (``half`` is hx = hy or the pair),
    on the given sides (+x, -x, +y, -y); ``material`` is one for all or one per side."""
    hx, hy = (half, half) if np.isscalar(half) else half
    spec = {"+x": ((hx + 0.05, 0.0), 90, (1.0, 0.0, 0.0), hy), "-x": ((-hx - 0.05, 0.0), 90, (-1.0, 0.0, 0.0), hy),
            "+y": ((0.0, hy + 0.05), 0, (0.0, 1.0, 0.0), hx), "-y": ((0.0, -hy - 0.05), 0, (0.0, -1.0, 0.0), hx)}
    out = []
    for side in sides:
        (x, y), yaw, probe, along = spec[side]
        mat = material if isinstance(material, str) else material[side]
        out.append(SceneObject(f"wall {side}", box(2 * along + 0.2, 0.1, height), mat, _pose(x, y, yaw_deg=yaw),
                               texture_offset=(0.37 * len(out), 0.0), probe_direction=probe))
    return out


def room_layout() -> Layout:
    """The ``room`` scene; its camera walks a loop of radius 1.2 m at 1.4 m, looking across the room."""
    rng = _layout_rng("room")
    legs = merge([frustum(0.025, 0.025, 0.72, 12).transformed(_pose(sx * 0.55, sy * 0.3))
                  for sx in (-1, 1) for sy in (-1, 1)])
    objects = [
        _floor("flooring", 4.0, 4.0),
        *_walls(2.0, 2.5, "painted_wall", ("+x", "-x", "+y", "-y")),
        SceneObject("ceiling", box(4.2, 4.2, 0.05), "painted_wall", _pose(z=2.5),
                    probe_direction=(0.0, 0.0, 1.0)),
        SceneObject("rug", box(1.6, 1.0, 0.01), "carpet", _pose(-0.6, 0.8)),
        SceneObject("table top", box(1.2, 0.7, 0.04), "wood", _pose(0.7, 0.5, 0.72)),
        SceneObject("table legs", legs, "metal", _pose(0.7, 0.5), probe_direction=(1.0, 0.0, 0.0)),
        SceneObject("plastic box", box(0.4, 0.3, 0.3), "plastic", _pose(-1.3, -1.2, yaw_deg=20)),
        SceneObject("concrete pillar", box(0.3, 0.3, 2.5), "concrete", _pose(1.65, -1.65),
                    probe_direction=(1.0, 0.0, 0.0)),
        SceneObject("foam mat", box(0.6, 0.4, 0.02), "soft_rubber", _pose(-0.2, -0.9, yaw_deg=10),
                    looks_like="carpet"),
        SceneObject("traffic cone", _traffic_cone(), "hard_rubber", _pose(0.9, -0.7, yaw_deg=-20)),
        SceneObject("rock", lumpy_rock(0.25, 0.25, rng), "rocks", _pose(-1.4, 0.2)),
        SceneObject("plywood sheet", box(0.8, 0.02, 1.2), "plywood", _pose(0.0, 1.93),
                    probe_direction=(0.0, 1.0, 0.0)),
        SceneObject("pebble tray", box(0.5, 0.5, 0.05), "pebbles", _pose(1.45, 1.45)),
    ]
    k = 24
    a = np.linspace(0.0, 2 * np.pi, k, endpoint=False)
    eyes = np.column_stack([1.2 * np.cos(a), 1.2 * np.sin(a), np.full(k, 1.4)])
    b = a + np.radians(150)
    targets = np.column_stack([1.2 * np.cos(b), 1.2 * np.sin(b), np.full(k, 0.4)])

    def path(n: int, seed: int) -> np.ndarray:
        return hand_held(walk_through(eyes, targets, n, closed=True), seed)

    light = Lighting(direction=(0.45, -0.35, 0.8), ambient=0.55, diffuse=0.5)
    return Layout("room", objects, path, 90, light)


NAMED_LAYOUTS: dict[str, Callable[[], Layout]] = {
    "cone": cone_layout, "board": board_layout, "ice": ice_layout, "room": room_layout}
NAMED_SCENES = tuple(NAMED_LAYOUTS)

FLOOR_MATERIALS = ("carpet", "concrete", "flooring", "grass", "ice", "pebbles", "plywood", "rocks", "snow",
                   "wood")
WALL_MATERIALS = ("painted_wall", "concrete", "plywood", "wood")


def _random_mesh(kind: str, rng: np.random.Generator) -> tuple[TriMesh, float]:
    """A random mesh of ``kind`` and the radius of a disc that holds its footprint."""
    if kind == "box":
        sx, sy, sz = rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.6), rng.uniform(0.1, 0.7)
        return box(sx, sy, sz), 0.5 * np.hypot(sx, sy)
    if kind == "cylinder":
        r = rng.uniform(0.08, 0.25)
        return frustum(r, r, rng.uniform(0.1, 0.8)), r
    if kind == "cone":
        r = rng.uniform(0.1, 0.25)
        return frustum(r, rng.uniform(0.01, 0.1), rng.uniform(0.2, 0.7)), r
    if kind == "slab":
        sx, sy = rng.uniform(0.3, 1.0), rng.uniform(0.3, 1.0)
        return box(sx, sy, rng.uniform(0.005, 0.03)), 0.5 * np.hypot(sx, sy)
    if kind == "patch":
        r = rng.uniform(0.2, 0.5)
        return prism(blob(r, rng), rng.uniform(0.004, 0.02)), 1.3 * r
    if kind == "rock":
        r = rng.uniform(0.1, 0.3)
        return lumpy_rock(r, rng.uniform(0.08, 0.3), rng), 1.3 * r
    sx, sy = rng.uniform(0.6, 1.2), rng.uniform(0.15, 0.3)
    return box(sx, sy, rng.uniform(0.02, 0.04)), 0.5 * np.hypot(sx, sy)


_KINDS = ("box", "cylinder", "cone", "slab", "patch", "rock", "board")


def random_scene(seed: int, camouflage: float = 0.0) -> Layout:
    """A random layout from ``seed``: a floor of 1.8-3.5 m, sometimes walls, 2-7 objects of random shapes
    and materials, random light and a random hand-held orbit. Each object wears another material's look
    with probability ``camouflage``."""
    rng = np.random.default_rng([seed, 0x7A2D])
    names = default_library().names
    sx, sy = rng.uniform(1.8, 3.5, size=2)
    objects = [_floor(str(rng.choice(FLOOR_MATERIALS)), sx, sy, tuple(rng.uniform(0, 2, 2)))]
    walled = rng.uniform() < 0.4
    half = min(sx, sy) / 2
    if walled:
        sides = tuple(s for s in ("+x", "-x", "+y", "-y") if rng.uniform() < 0.6) or ("+y",)
        objects[0] = _floor(objects[0].material, 2 * half, 2 * half, objects[0].texture_offset)
        objects += _walls(half, rng.uniform(1.8, 2.6), str(rng.choice(WALL_MATERIALS)), sides)
        sx = sy = 2 * half
    placed: list[tuple[float, float, float]] = []
    for i in range(int(rng.integers(2, 8))):
        kind = str(rng.choice(_KINDS))
        mesh, radius = _random_mesh(kind, rng)
        material = str(rng.choice(names))
        look = str(rng.choice([n for n in names if n != material])) if rng.uniform() < camouflage else None
        for _ in range(50):
            x = rng.uniform(-sx / 2 + radius, sx / 2 - radius) if sx > 2 * radius else 0.0
            y = rng.uniform(-sy / 2 + radius, sy / 2 - radius) if sy > 2 * radius else 0.0
            if all(np.hypot(x - px, y - py) > radius + pr + 0.05 for px, py, pr in placed):
                placed.append((x, y, radius))
                objects.append(SceneObject(f"{kind} {i + 1}", mesh, material,
                                           _pose(x, y, yaw_deg=rng.uniform(0, 360)), looks_like=look,
                                           texture_offset=tuple(rng.uniform(0, 2, 2))))
                break
    elevation = np.radians(rng.uniform(30, 80))
    azimuth = rng.uniform(0, 2 * np.pi)
    light = Lighting((np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)),
                     ambient=rng.uniform(0.25, 0.5), diffuse=rng.uniform(0.5, 0.9))
    # Inside the walls when there are any, otherwise outside the floor's inscribed circle looking in.
    radius = rng.uniform(0.5, 0.8) * half if walled else rng.uniform(1.1, 1.6) * max(0.5 * max(sx, sy), 1.0)
    path = _orbit_path(radius, rng.uniform(0.7, 1.6), rng.uniform(0, 360), rng.uniform(90, 360),
                       rng.uniform(0.0, 0.3))
    return Layout(f"random:{seed}", objects, path, 40, light)


INDOOR_FLOOR_MATERIALS = ("carpet", "concrete", "flooring", "plywood", "wood", "painted_wall", "metal", "plastic")
"""Floors of ``random_room``: what indoor floors are made of or painted as."""


def _furniture(kind: str, rng: np.random.Generator, names: list[str]) -> list[tuple[str, TriMesh, str, float, float]]:
    """One piece of furniture of ``kind`` as parts ``(name, mesh, material, footprint radius, top z)``, in
    its own frame (floor at z = 0)."""
    pick = lambda: str(rng.choice(names))  # noqa: E731
    if kind == "table":
        sx, sy, h = rng.uniform(0.6, 1.6), rng.uniform(0.45, 0.9), rng.uniform(0.45, 0.8)
        r = rng.uniform(0.015, 0.04)
        legs = merge([frustum(r, r, h - 0.04, 10).transformed(_pose(ax * (sx / 2 - 0.06), ay * (sy / 2 - 0.06)))
                      for ax in (-1, 1) for ay in (-1, 1)])
        return [("table top", _lifted(box(sx, sy, 0.04), h - 0.04), pick(), 0.5 * np.hypot(sx, sy), h),
                ("table legs", legs, pick(), 0.5 * np.hypot(sx, sy), h)]
    if kind == "cabinet":
        sx, sy, h = rng.uniform(0.4, 1.3), rng.uniform(0.3, 0.6), rng.uniform(0.5, 2.0)
        return [("cabinet", box(sx, sy, h), pick(), 0.5 * np.hypot(sx, sy), h)]
    if kind == "rug":
        sx, sy = rng.uniform(0.5, 2.2), rng.uniform(0.4, 1.6)
        return [("rug", box(sx, sy, rng.uniform(0.005, 0.02)), pick(), 0.5 * np.hypot(sx, sy), 0.02)]
    if kind == "sheet":
        sx, h = rng.uniform(0.4, 1.3), rng.uniform(0.5, 1.6)
        return [("sheet", box(sx, 0.02, h), pick(), 0.5 * sx, h)]
    if kind == "pillar":
        s = rng.uniform(0.15, 0.45)
        return [("pillar", box(s, s, 3.2), pick(), 0.71 * s, 3.2)]
    if kind == "tray":
        sx, sy = rng.uniform(0.25, 0.7), rng.uniform(0.25, 0.7)
        return [("tray", box(sx, sy, rng.uniform(0.03, 0.08)), pick(), 0.5 * np.hypot(sx, sy), 0.08)]
    mesh, radius = _random_mesh(kind, rng)
    return [(kind, mesh, pick(), radius, float(mesh.bounds()[1][2]))]


_ROOM_KINDS = ("table", "cabinet", "rug", "sheet", "pillar", "tray", *_KINDS)


def random_room(seed: int, camouflage: float = 0.0) -> Layout:
    """A random indoor room from ``seed``: 2.5-6 m by 2.5-6 m, 2.2-3 m high, walls of one or several
    materials, often a ceiling, 6-15 pieces of furniture and objects (tables with legs, cabinets, rugs, sheets
    against the walls, pillars, trays, the random scenes' shapes; small things on tables), random light and
    exposure, and a hand-held walk inside the room at 0.4-1.9 m looking across it (surfaces 0.3-6 m away).
    Each object wears another material's look with probability ``camouflage``."""
    rng = np.random.default_rng([seed, 0x400A])
    names = default_library().names
    hx, hy = rng.uniform(1.25, 3.0, size=2)
    height = rng.uniform(2.2, 3.0)
    objects = [_floor(str(rng.choice(INDOOR_FLOOR_MATERIALS)), 2 * hx, 2 * hy, tuple(rng.uniform(0, 2, 2)))]
    sides = ("+x", "-x", "+y", "-y")
    wall = str(rng.choice(WALL_MATERIALS))
    objects += _walls((hx, hy), height, {s: wall if rng.uniform() < 0.7 else str(rng.choice(WALL_MATERIALS))
                                         for s in sides}, sides)
    if rng.uniform() < 0.7:
        objects.append(SceneObject("ceiling", box(2 * hx + 0.2, 2 * hy + 0.2, 0.05), str(rng.choice(WALL_MATERIALS)),
                                   _pose(z=height), texture_offset=tuple(rng.uniform(0, 2, 2)),
                                   probe_direction=(0.0, 0.0, 1.0)))
    placed: list[tuple[float, float, float, float]] = []  # x, y, footprint radius, top z
    tops: list[tuple[float, float, float, float]] = []  # table tops: x, y, half size, z

    def add(name: str, mesh: TriMesh, material: str, pose: np.ndarray,
            probe: tuple[float, float, float] = (0.0, 0.0, -1.0)) -> None:
        look = str(rng.choice([n for n in names if n != material])) if rng.uniform() < camouflage else None
        objects.append(SceneObject(f"{name} {len(objects)}", mesh, material, pose, looks_like=look,
                                   texture_offset=tuple(rng.uniform(0, 2, 2)), probe_direction=probe))

    for _ in range(int(rng.integers(6, 16))):
        kind = str(rng.choice(_ROOM_KINDS))
        parts = _furniture(kind, rng, names)
        radius, top = parts[0][3], max(p[4] for p in parts)
        against_wall = kind in ("cabinet", "sheet") or (kind == "pillar" and rng.uniform() < 0.5)
        for _ in range(50):
            side = int(rng.integers(4))
            if against_wall:
                depth = 0.3 if kind == "cabinet" else 0.02
                along = rng.uniform(-1, 1) * ((hy if side < 2 else hx) - radius)
                x, y, yaw = ((hx - depth, along, 90.0), (-hx + depth, along, 90.0),
                             (along, hy - depth, 0.0), (along, -hy + depth, 0.0))[side]
            else:
                x, y = rng.uniform(-hx + radius, hx - radius), rng.uniform(-hy + radius, hy - radius)
                yaw = rng.uniform(0, 360)
            if all(np.hypot(x - px, y - py) > radius + pr + 0.05 for px, py, pr, _ in placed):
                placed.append((x, y, radius, top))
                # Probes reach vertical things from the room's side (towards their wall), legs sideways.
                outwards = ((1.0, 0.0, 0.0), (-1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, -1.0, 0.0))[side]
                for name, mesh, material, _, _ in parts:
                    probe = outwards if against_wall and kind != "cabinet" else \
                        (1.0, 0.0, 0.0) if name == "table legs" or (kind == "pillar") else (0.0, 0.0, -1.0)
                    add(name, mesh, material, _pose(x, y, yaw_deg=yaw), probe)
                if kind == "table":
                    tops.append((x, y, 0.25 * radius, top))
                break
    for x, y, half, z in tops:
        for _ in range(int(rng.integers(0, 3))):
            mesh, _ = _random_mesh(str(rng.choice(("box", "cylinder", "cone", "rock"))), rng)
            mesh = mesh.transformed(np.diag([0.5, 0.5, 0.5, 1.0]))
            add("on table", mesh, str(rng.choice(names)), _pose(x + rng.uniform(-half, half),
                                                                y + rng.uniform(-half, half), z))
    elevation = np.radians(rng.uniform(30, 85))
    azimuth = rng.uniform(0, 2 * np.pi)
    light = Lighting((np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)),
                     ambient=rng.uniform(0.2, 0.65), diffuse=rng.uniform(0.3, 0.9))
    eyes, targets = _room_walk(rng, hx, hy, placed)

    def path(n: int, seed: int) -> np.ndarray:
        return hand_held(walk_through(eyes, targets, n), seed)

    return Layout(f"random-room:{seed}", objects, path, 60, light)


def _room_walk(rng: np.random.Generator, hx: float, hy: float,
               placed: list[tuple[float, float, float, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints of a walk inside the room whose path keeps clear of the furniture it would walk into, and
    the points it looks at: mostly furniture a metre or more away, sometimes anywhere, sometimes the floor
    close by."""
    m = 0.35
    for attempt in range(60):
        k = int(rng.integers(3, 6))
        eyes = np.column_stack([rng.uniform(-hx + m, hx - m, k), rng.uniform(-hy + m, hy - m, k),
                                rng.uniform(0.4, 1.9, k)])
        s = np.linspace(0.0, 1.0, 40)
        path = np.vstack([a + (b - a) * t for a, b in zip(eyes[:-1], eyes[1:]) for t in s])
        clear = all(((np.hypot(path[:, 0] - x, path[:, 1] - y) > r + 0.2) | (path[:, 2] > top + 0.25)).all()
                    for x, y, r, top in placed)
        if clear or attempt == 59:
            break
    targets = np.empty((k, 3))
    for j in range(k):
        for _ in range(20):  # mostly furniture, at least a metre away
            if placed and rng.uniform() < 0.65:
                x, y, _, top = placed[int(rng.integers(len(placed)))]
                targets[j] = (x, y, rng.uniform(0.0, min(top, 1.2)))
            else:
                targets[j] = (rng.uniform(-hx, hx), rng.uniform(-hy, hy), rng.uniform(0.0, 1.2))
            if np.hypot(*(targets[j, :2] - eyes[j, :2])) > 1.0:
                break
    near = rng.uniform(size=k) < 0.2
    direction = rng.normal(size=(k, 3)) * (1.0, 1.0, 0.3) - (0.0, 0.0, 0.6)
    targets[near] = eyes[near] + 0.8 * direction[near] / np.linalg.norm(direction[near], axis=1, keepdims=True)
    return eyes, targets
