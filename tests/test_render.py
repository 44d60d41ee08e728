"""Pictures (fusion.render): seen from where the recording looked, upright and framed; legends beside the
mesh, readable whatever the class colour; the map keeps the camera poses that the picture looks from."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import app
from fusion import SemanticMap, load_map, save_map, write_outputs
from fusion.render import (ELEVATION_DEG, LEGEND_FILL, VIEW_ANGLE_DEG, Z_UP_EYE, Panel, frame_view, legend_rows,
                           panel_boxes, render_panels, view_from_cameras, view_from_mesh)
from inference.errors import InputError
from inference.library import default_library
from scenes import make_scene

SIZE = (400, 300)
FLOOR, BOX = (40, 90, 220), (220, 40, 40)


def grid(x: tuple[float, float], z: tuple[float, float], y: float, n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A plane y = const over x and z, its triangles facing -y (up in a camera-frame world)."""
    X, Z = np.meshgrid(np.linspace(*x, n), np.linspace(*z, n), indexing="ij")
    v = np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], axis=1)
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    t = np.concatenate([np.stack([a, a + n + 1, a + 1], 1), np.stack([a, a + n, a + n + 1], 1)])
    return v, t


def cube(lo: tuple[float, float, float], hi: tuple[float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    v = np.array([[(lo, hi)[k >> 2 & 1][0], (lo, hi)[k >> 1 & 1][1], (lo, hi)[k & 1][2]] for k in range(8)], float)
    t = np.array([(0, 1, 3), (0, 3, 2), (4, 6, 7), (4, 7, 5), (0, 4, 5), (0, 5, 1), (2, 3, 7), (2, 7, 6),
                  (0, 2, 6), (0, 6, 4), (1, 5, 7), (1, 7, 3)])
    return v, t


def camera_world_scene() -> Panel:
    """A floor at y = +1 (blue) with a box standing on it (red), in a camera-frame world: y down, z forward."""
    fv, ft = grid((-1.5, 1.5), (1.5, 4.5), 1.0)
    bv, bt = cube((-0.4, 0.2, 2.6), (0.4, 1.0, 3.4))
    colors = np.concatenate([np.tile(FLOOR, (len(fv), 1)), np.tile(BOX, (len(bv), 1))]).astype(np.uint8)
    return Panel(np.concatenate([fv, bv]), np.concatenate([ft, bt + len(fv)]), colors, "room")


def level_cameras() -> np.ndarray:
    """Three cameras near the origin looking along +z, held level (their y axis is the world's y)."""
    poses = np.stack([np.eye(4)] * 3)
    poses[:, 0, 3] = (-0.2, 0.0, 0.2)
    return poses


def pixels(path, box) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"))[box.y0:box.y1, box.x0:box.x1].astype(np.int64)


def is_floor(img: np.ndarray) -> np.ndarray:
    return img[..., 2] > img[..., 0] + 60


def is_box(img: np.ndarray) -> np.ndarray:
    return (img[..., 0] > img[..., 2] + 60) & (img[..., 0] > img[..., 1] + 60)


def project(view, points: np.ndarray, aspect: float) -> tuple[np.ndarray, np.ndarray]:
    """(normalised image coordinates (n, 2), depth (n,)) of points seen from a pyvista view."""
    eye, focal, up = (np.asarray(a, dtype=np.float64) for a in view)
    f = (focal - eye) / np.linalg.norm(focal - eye)
    r = np.cross(f, up)
    p = points - eye
    depth = p @ f
    t = np.tan(np.radians(VIEW_ANGLE_DEG) / 2)
    return np.stack([p @ r / (depth * t * aspect), p @ up / (depth * t)], axis=1), depth


def elevation(view, up: np.ndarray) -> float:
    """Degrees the view looks below the plane perpendicular to ``up``."""
    eye, focal, _ = (np.asarray(a, dtype=np.float64) for a in view)
    f = (focal - eye) / np.linalg.norm(focal - eye)
    return float(np.degrees(np.arcsin(-f @ up / np.linalg.norm(up))))


# -- the picture is upright and framed -----------------------------------------------------------------------

@pytest.mark.parametrize("with_cameras", [True, False])
def test_camera_frame_world_renders_upright_and_not_edge_on(tmp_path, with_cameras):
    """A floor with a box on it, in the first camera's frame (y down): the mesh fills a good share of the
    view, the floor shows as an area (not a line) in the lower part, the box above it. Seen from the cameras,
    or, without them, by the mesh-only guess (the floor faces -y, so the world is a camera frame)."""
    panel = camera_world_scene()
    path = render_panels([panel], tmp_path / "r.png", SIZE, cameras=level_cameras() if with_cameras else None)
    view_box, _ = panel_boxes(panel, SIZE)
    img = pixels(path, view_box)
    h = img.shape[0]
    rows = np.arange(h)[:, None] * np.ones(img.shape[1])
    floor, box = is_floor(img), is_box(img)
    assert (img < 250).any(axis=-1).mean() > 0.15
    assert floor.mean() > 0.15 and box.mean() > 0.01
    assert np.ptp(rows[floor]) > 0.3 * h  # an area, not edge-on
    assert rows[floor].mean() > rows[box].mean() + 0.08 * h  # the floor below, the box above


def test_mesh_only_view_keeps_the_three_quarter_view_for_z_up_worlds():
    """Without cameras a world whose floor faces +z is seen from Z_UP_EYE with z up (the picture the
    built-in z-up scenes always had)."""
    panel = camera_world_scene()
    z_up = panel.vertices[:, [0, 2, 1]] * (1.0, 1.0, -1.0)  # (x, y, z) camera frame -> (x, z, -y): z up
    view = view_from_mesh(z_up, panel.triangles, 1.2)
    assert view == frame_view(-np.asarray(Z_UP_EYE), np.array([0.0, 0.0, 1.0]), z_up, 1.2)
    assert view_from_mesh(panel.vertices, panel.triangles, 1.2) == view_from_cameras(np.eye(4), panel.vertices,
                                                                                    1.2)


# -- view_from_cameras ------------------------------------------------------------------------------------------

def random_rig(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Cameras near the origin looking roughly along +z (pitched up to 40 degrees down), and a cloud of
    points in front of them."""
    poses = []
    for _ in range(5):
        pitch, yaw = np.radians(rng.uniform(-40, 0)), np.radians(rng.uniform(-30, 30))
        rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
        ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = ry @ rx, rng.uniform(-0.3, 0.3, 3)
        poses.append(T)
    points = rng.uniform((-2.0, -0.5, 1.0), (2.0, 1.5, 5.0), (200, 3))
    return np.stack(poses), points


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("aspect", [0.6, 1.0, 1.8])
def test_view_from_cameras_frames_every_vertex_and_is_tight(seed, aspect):
    poses, points = random_rig(np.random.default_rng(seed))
    uv, depth = project(view_from_cameras(poses, points, aspect), points, aspect)
    assert (depth > 0).all()
    assert np.abs(uv).max() <= 1.0 and np.abs(uv).max() > 0.9


@pytest.mark.parametrize("seed", range(4))
def test_view_from_cameras_is_upright_as_the_cameras_were_whatever_the_world_axes(seed):
    """Up is the cameras' mean -y (made perpendicular to the view); moving the rig and the mesh together
    moves the view with them: nothing assumes a world axis is up."""
    rng = np.random.default_rng(seed)
    poses, points = random_rig(rng)
    view = view_from_cameras(poses, points, 1.2)
    eye, focal, up = (np.asarray(a) for a in view)
    f = (focal - eye) / np.linalg.norm(focal - eye)
    g = -poses[:, :3, 1].mean(axis=0)
    g_view = g - (g @ f) * f
    assert abs(np.linalg.norm(up) - 1) < 1e-9 and abs(up @ f) < 1e-9
    assert up @ g_view / np.linalg.norm(g_view) > 0.999
    assert ELEVATION_DEG[0] - 1e-6 <= elevation(view, g) <= ELEVATION_DEG[1] + 1e-6
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = random_rotation(rng), rng.normal(size=3)
    moved = view_from_cameras(M @ poses, points @ M[:3, :3].T + M[:3, 3], 1.2)
    np.testing.assert_allclose(moved[0], M[:3, :3] @ eye + M[:3, 3], atol=1e-9)
    np.testing.assert_allclose(moved[1], M[:3, :3] @ focal + M[:3, 3], atol=1e-9)
    np.testing.assert_allclose(moved[2], M[:3, :3] @ up, atol=1e-9)


def test_view_from_cameras_looks_down_between_the_elevation_limits():
    """Below the cameras' horizon (their mean -y): level cameras give a view tilted down to the lower limit
    (not edge-on); cameras in a room looking round, steeply down: the upper limit (not straight down); a
    camera looking straight down at a desk (its horizon is then the desk's plane, image up the far side): the
    lower limit, still framed."""
    floor = camera_world_scene().vertices
    assert elevation(view_from_cameras(level_cameras(), floor), np.array([0.0, -1.0, 0.0])) == pytest.approx(
        ELEVATION_DEG[0])
    round_room = []
    for yaw in np.radians(np.arange(0, 360, 30)):  # at the room's centre, looking round, 80 degrees down
        pitch = np.radians(-80)
        rx = np.array([[1, 0, 0], [0, np.cos(pitch), -np.sin(pitch)], [0, np.sin(pitch), np.cos(pitch)]])
        ry = np.array([[np.cos(yaw), 0, np.sin(yaw)], [0, 1, 0], [-np.sin(yaw), 0, np.cos(yaw)]])
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = ry @ rx, (0.0, -0.5, 3.0)
        round_room.append(T)
    view = view_from_cameras(np.stack(round_room), floor)
    assert elevation(view, np.array([0.0, -1.0, 0.0])) == pytest.approx(ELEVATION_DEG[1])
    desk = np.eye(4)
    desk[:3, :3] = [[1, 0, 0], [0, 0, 1], [0, -1, 0]]  # forward +y (down onto the floor), image up +z
    desk[:3, 3] = (0.0, -1.0, 3.0)
    view = view_from_cameras(desk, floor)
    assert elevation(view, np.array([0.0, 0.0, 1.0])) == pytest.approx(ELEVATION_DEG[0])
    uv, depth = project(view, floor, 1.0)
    assert (depth > 0).all() and np.abs(uv).max() <= 1.0


def test_panels_of_one_mesh_each_show_their_own_colours_and_markers(tmp_path):
    """Panels drawn one after the other by one plotter: the second panel of the same mesh (its colours
    changed in place), a panel with a legend (a narrower view) and one of another mesh each show their own
    colours, and markers only where their panel has them."""
    scene = camera_world_scene()
    blue = Panel(scene.vertices, scene.triangles, np.tile(FLOOR, (len(scene.vertices), 1)).astype(np.uint8), "a",
                 markers=np.array([[-0.8, 0.9, 2.2]]))
    red = Panel(scene.vertices, scene.triangles, np.tile(BOX, (len(scene.vertices), 1)).astype(np.uint8), "b",
                [("x", (0, 0, 0))])
    other = camera_world_scene()
    panels = [blue, red, other, blue]
    path = render_panels(panels, tmp_path / "r.png", SIZE, cameras=level_cameras())
    img = np.asarray(Image.open(path).convert("RGB")).astype(np.int64)
    views = []
    for i, panel in enumerate(panels):
        box, _ = panel_boxes(panel, SIZE)
        views.append(img[box.y0:box.y1, i * SIZE[0] + box.x0:i * SIZE[0] + box.x1])
    dark = [float((v.max(axis=-1) < 40).mean()) for v in views]
    assert is_floor(views[0]).mean() > 0.1 and is_box(views[0]).mean() == 0 and dark[0] > 0
    assert is_box(views[1]).mean() > 0.1 and is_floor(views[1]).mean() == 0 and dark[1] == 0
    assert is_floor(views[2]).mean() > 0.1 and is_box(views[2]).mean() > 0.01 and dark[2] == 0
    np.testing.assert_array_equal(views[3], views[0])


def test_the_edges_of_a_mesh_are_antialiased(tmp_path):
    """A flat red square seen at a slant on white: without antialiasing every drawn pixel is either the face's
    one colour or the background; antialiased, its edges blend the two."""
    vertices = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=float)
    panel = Panel(vertices, np.array([[0, 1, 2], [0, 2, 3]]), np.tile([200, 30, 30], (4, 1)).astype(np.uint8))
    box, _ = panel_boxes(panel, SIZE)
    img = np.asarray(Image.open(render_panels([panel], tmp_path / "r.png", SIZE)).convert("RGB")).astype(int)
    view = img[box.y0:box.y1, box.x0:box.x1]
    drawn = np.abs(view - 255).max(axis=-1) > 8
    colors, counts = np.unique(view[drawn], axis=0, return_counts=True)
    face = colors[counts.argmax()]
    blended = drawn & (np.abs(view - face).max(axis=-1) > 8)
    assert drawn.sum() > 1000 and blended.sum() > 0.01 * drawn.sum()


# -- legends ------------------------------------------------------------------------------------------------------

def test_legend_strip_never_covers_the_mesh(tmp_path):
    """A green wall filling the view and a long legend: no green pixel in either panel's legend strip, while
    the wall reaches the view's right edge beside it."""
    v, t = grid((-2.0, 2.0), (-1.5, 1.5), 0.0)
    wall = v[:, [0, 2, 1]] + (0.0, 0.0, 3.0)  # the plane z = 3 in front of a camera at the origin
    entries = [(f"class {i}", (255, 255, 255)) for i in range(20)]
    panel = Panel(wall, t, np.tile((0, 200, 0), (len(wall), 1)).astype(np.uint8), "wall", entries)
    path = render_panels([panel, panel], tmp_path / "r.png", SIZE, cameras=np.eye(4)[None])
    view_box, strip = panel_boxes(panel, SIZE)
    assert strip is not None and view_box.x1 <= strip.x0
    img = np.asarray(Image.open(path).convert("RGB")).astype(np.int64)
    green = (img[..., 1] > img[..., 0] + 80) & (img[..., 1] > img[..., 2] + 80)
    for i in range(2):
        x = i * SIZE[0]
        assert not green[strip.y0:strip.y1, x + strip.x0:x + strip.x1].any()
        assert (img[strip.y0:strip.y1, x + strip.x0:x + strip.x1] == LEGEND_FILL).all(axis=-1).mean() > 0.3
        cols = np.flatnonzero(green[view_box.y0:view_box.y1, x + view_box.x0:x + view_box.x1].any(axis=0))
        assert cols.max() > 0.9 * (view_box.x1 - view_box.x0)


def test_a_white_class_is_named_in_dark_text_beside_a_bordered_swatch(tmp_path):
    panel = camera_world_scene()
    panel.legend = [("snow", (255, 255, 255))]
    path = render_panels([panel], tmp_path / "r.png", SIZE, cameras=level_cameras())
    _, strip = panel_boxes(panel, SIZE)
    box, [(swatch, (tx, ty))] = legend_rows(panel.legend, strip)
    img = np.asarray(Image.open(path).convert("RGB")).astype(np.int64)
    assert img[box.y0 + 2, box.x0 + 2].min() >= 220  # the legend's ground is light
    assert (img[swatch.y0 + 2:swatch.y1 - 2, swatch.x0 + 2:swatch.x1 - 2] == 255).all()
    ring = np.concatenate([img[swatch.y0, swatch.x0:swatch.x1], img[swatch.y1 - 1, swatch.x0:swatch.x1],
                           img[swatch.y0:swatch.y1, swatch.x0], img[swatch.y0:swatch.y1, swatch.x1 - 1]])
    assert (ring.max(axis=-1) < 80).all()  # the white swatch has a dark border
    text = img[ty - 8:ty + 8, tx:box.x1 - 2]
    assert (text.max(axis=-1) < 100).sum() > 15  # the name is dark text on the light box


# -- the map keeps its cameras ------------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def small_map() -> tuple[SemanticMap, np.ndarray]:
    """A map of three frames of the cone scene, and the frames' camera poses."""
    seq = make_scene("cone", noise=False, frames=3, width=64, height=48, seed=0)
    m = SemanticMap(default_library(), voxel_size=0.04)
    for f in seq.frames:
        m.integrate(f.depth, f.color, f.labels, seq.intrinsics, f.pose)
    return m, np.stack([f.pose for f in seq.frames])


def test_map_round_trip_keeps_the_cameras_and_old_maps_without_them_load(small_map, tmp_path):
    smap, poses = small_map
    np.testing.assert_array_equal(np.array(smap.cameras), poses)
    path = save_map(smap, tmp_path / "map.npz")
    np.testing.assert_array_equal(np.array(load_map(path).cameras), poses)
    with np.load(path) as npz:
        arrays = {k: npz[k] for k in npz.files}
    old = tmp_path / "old.npz"
    np.savez(old, **{k: v for k, v in arrays.items() if k != "cameras"})
    assert load_map(old).cameras == []
    for bad in (np.full((2, 4, 4), np.nan), np.zeros((2, 3, 4))):
        damaged = tmp_path / "bad.npz"
        np.savez(damaged, **dict(arrays, cameras=bad))
        with pytest.raises(InputError, match="cameras"):
            load_map(damaged)


def test_render_png_looks_from_the_cameras_the_map_was_built_from(small_map, tmp_path, monkeypatch):
    import fusion.render
    from fusion.pipeline import MapRun

    smap, poses = small_map
    seen = {}
    monkeypatch.setattr(fusion.render, "render_panels", lambda panels, shot, **kw: seen.update(kw, panels=panels))
    write_outputs(MapRun(smap, make_scene("cone", noise=False, frames=3, width=64, height=48), "labels", False),
                  tmp_path)
    assert len(seen["panels"]) == 3
    np.testing.assert_array_equal(np.array(seen["cameras"]), poses)


def test_view_of_a_map_looks_from_its_cameras(small_map, tmp_path, monkeypatch):
    import fusion.render

    smap, poses = small_map
    path = save_map(smap, tmp_path / "map.npz")
    seen = {}
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.setattr(fusion.render, "render_panels", lambda panels, shot, **kw: seen.update(kw))
    assert app.main(["view", str(path), "--screenshot", str(tmp_path / "v.png")]) == 0
    np.testing.assert_array_equal(np.array(seen["cameras"]), poses)


def test_the_legend_names_vertices_without_class_evidence_unknown_in_grey():
    from fusion.mesh import UNKNOWN_COLOR, SemanticMesh
    from fusion.render import legend

    lib = default_library()
    labels = np.array([0] * 50 + [255] * 50, dtype=np.uint8)
    mesh = SemanticMesh(np.zeros((100, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros((100, 3), np.uint8),
                        properties={"label": labels})
    assert legend(mesh, lib) == [(lib.names[0], tuple(int(c) for c in lib.colors()[0])), ("unknown", UNKNOWN_COLOR)]
    mesh.properties["label"] = np.zeros(100, np.uint8)
    assert [name for name, _ in legend(mesh, lib)] == [lib.names[0]]


def test_pictures_of_large_meshes_are_clustered_to_about_the_vertex_budget():
    """A mesh over the picture's vertex budget is drawn from one vertex per cell: about the budget, every
    triangle over three distinct kept vertices; a small mesh is drawn whole."""
    import open3d as o3d
    from fusion.render import cluster

    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=150)
    v, t = np.asarray(sphere.vertices), np.asarray(sphere.triangles)
    kept, tri = cluster(v, t, max_vertices=4000)
    assert 2000 <= len(kept) <= 8000 and len(v) > 20000
    assert tri.max() < len(kept) and len(tri) > 2 * 2000
    assert ((tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])).all()
    small, same = cluster(v[:100], t[:10], max_vertices=4000)
    assert np.array_equal(small, np.arange(100)) and np.array_equal(same, t[:10])


def test_clustering_keeps_the_first_vertex_of_each_cell_whether_the_cells_fit_a_table_or_not():
    """The cells' first vertices and the triangles over them are those a sort by cell gives, for a sphere
    (its cells fit a table) and for the same sphere beside a far copy of it (too many empty cells between:
    the sort itself runs)."""
    import open3d as o3d
    from fusion.render import cluster

    sphere = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=60)
    v, t = np.asarray(sphere.vertices), np.asarray(sphere.triangles)
    rng = np.random.default_rng(0)
    order = rng.permutation(len(v))  # vertices in no particular order, so "first" matters
    v, t = v[order], np.argsort(order)[t]
    far = (np.concatenate([v, v + 500.0]), np.concatenate([t, t + len(v)]))
    for verts, tris in ((v, t), far):
        budget = len(verts) // 6
        kept, tri = cluster(verts, tris, max_vertices=budget)
        lo, hi = verts.min(axis=0), verts.max(axis=0)
        sample = tris[::max(1, len(tris) // 65536)]
        cell = np.median(np.linalg.norm(verts[sample[:, 0]] - verts[sample[:, 1]], axis=1)) * np.sqrt(len(verts) / budget)
        ijk = np.floor((verts - lo) / cell).astype(np.int64)
        _, first, inverse = np.unique(ijk, axis=0, return_index=True, return_inverse=True)
        expect = inverse.reshape(-1)[tris]
        expect = expect[(expect[:, 0] != expect[:, 1]) & (expect[:, 1] != expect[:, 2]) & (expect[:, 0] != expect[:, 2])]
        np.testing.assert_array_equal(kept, first)
        np.testing.assert_array_equal(tri, expect)
