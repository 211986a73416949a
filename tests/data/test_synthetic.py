"""Synthetic scans: reproducible, labelled consistently with the scene's geometry, occluded like a real scan."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest

from icm3d_cli.data.classes import INDOOR_CLASSES, INDOOR_STUFF, TABLETOP_CLASSES
from icm3d_cli.data.meshes import box_between, triangle_areas
from icm3d_cli.data.scene import SceneObject, SyntheticScene, Viewpoint
from icm3d_cli.data.synthetic import SensorConfig, generate_scan, generate_scans, render, scan_scene, stuff_to_background
from icm3d_cli.errors import UsageError

EXACT = SensorConfig(num_points=20_000, noise=0.0)


@pytest.fixture(scope="module")
def indoor():
    return render("indoor", seed=5, index=2, sensor_config=EXACT)


@pytest.fixture(scope="module")
def tabletop():
    return render("tabletop", seed=5, index=1, sensor_config=SensorConfig(num_points=20_000, noise=0.0, max_range=4.0))


@pytest.mark.parametrize("kind", ["indoor", "tabletop"])
def test_same_seed_same_scan_other_seed_other_scan(kind):
    a = generate_scan(kind, seed=11, index=3, num_points=5000)
    b = generate_scan(kind, seed=11, index=3, num_points=5000)
    c = generate_scan(kind, seed=12, index=3, num_points=5000)
    for name in ("xyz", "rgb", "semantic", "instance"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.xyz.shape != c.xyz.shape or not np.array_equal(a.xyz, c.xyz)


def test_scan_types_and_class_list(indoor):
    scan = indoor.scan
    assert scan.xyz.dtype == np.float32 and scan.xyz.shape == (20_000, 3)
    assert scan.rgb is not None and scan.rgb.dtype == np.uint8
    assert scan.semantic.dtype == np.int32 and scan.instance.dtype == np.int32
    assert scan.class_names == list(INDOOR_CLASSES)
    assert scan.semantic.min() >= 0 and scan.semantic.max() < len(INDOOR_CLASSES)
    assert abs(float(scan.xyz[:, 2].min())) < 0.06  # the floor is at z = 0


@pytest.mark.parametrize("which", ["indoor", "tabletop"])
def test_instances_are_consecutive_and_non_empty(which, request):
    scan = request.getfixturevalue(which).scan
    ids, counts = np.unique(scan.instance, return_counts=True)
    np.testing.assert_array_equal(ids, np.arange(1, len(ids) + 1))
    assert counts.min() >= 1 and len(ids) >= 5


@pytest.mark.parametrize("which", ["indoor", "tabletop"])
def test_every_point_lies_on_its_own_objects_surface(which, request):
    rendered = request.getfixturevalue(which)
    scan, scene = rendered.scan, rendered.scene
    class_of = {name: i for i, name in enumerate(scene.class_names)}
    for obj_index, inst in enumerate(rendered.instance_of_object):
        if inst == 0:
            continue
        obj = scene.objects[obj_index]
        mine = scan.instance == inst
        assert np.all(scan.semantic[mine] == class_of[obj.cls])
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(obj.mesh.vertices.astype(np.float32), obj.mesh.triangles.astype(np.uint32))
        dist = rs.compute_distance(scan.xyz[mine]).numpy()
        assert dist.max() < 2e-3, f"{obj.cls} instance {inst}: a point is {dist.max():.3f} m off its surface"


def test_range_noise_is_small_and_range_dependent():
    noisy = render("indoor", seed=5, index=2, sensor_config=SensorConfig(num_points=20_000))
    exact = render("indoor", seed=5, index=2, sensor_config=EXACT)
    assert len(noisy.scene.objects) == len(exact.scene.objects)
    rs = o3d.t.geometry.RaycastingScene()
    for obj in noisy.scene.objects:
        rs.add_triangles(obj.mesh.vertices.astype(np.float32), obj.mesh.triangles.astype(np.uint32))
    dist = rs.compute_distance(noisy.scan.xyz).numpy()
    assert 5e-4 < np.median(dist) < 0.01 and np.quantile(dist, 0.99) < 0.05


def _box_on_floor(eye):
    floor = SceneObject("floor", box_between((-3, -3, -0.05), (3, 3, 0)), np.full(3, 128.0))
    crate = SceneObject("box", box_between((-0.3, -0.3, 0), (0.3, 0.3, 0.5)), np.full(3, 200.0))
    return SyntheticScene("tabletop", TABLETOP_CLASSES, [floor, crate], [Viewpoint(eye)])


def test_floor_under_a_box_is_not_scanned():
    scene = _box_on_floor((0.0, 0.0, 2.0))
    scan = scan_scene(scene, np.random.default_rng(0), SensorConfig(num_points=30_000, noise=0.0, colour=False)).scan
    floor = scan.xyz[scan.semantic == TABLETOP_CLASSES.index("floor")]
    under = (np.abs(floor[:, 0]) < 0.29) & (np.abs(floor[:, 1]) < 0.29)
    assert len(floor) > 1000 and not under.any()
    assert scan.rgb is None


def test_far_side_of_a_box_is_not_scanned():
    scene = _box_on_floor((-2.0, 0.0, 0.25))
    scan = scan_scene(scene, np.random.default_rng(0), SensorConfig(num_points=30_000, noise=0.0)).scan
    crate = scan.xyz[scan.semantic == TABLETOP_CLASSES.index("box")]
    assert np.isclose(crate[:, 0], -0.3, atol=1e-3).sum() > 100  # the face towards the scanner
    assert not np.isclose(crate[:, 0], 0.3, atol=1e-3).any()  # the face away from it
    # the floor right behind the box is in its shadow
    floor = scan.xyz[scan.semantic == 0]
    assert not ((floor[:, 0] > 0.31) & (floor[:, 0] < 0.6) & (np.abs(floor[:, 1]) < 0.2)).any()


def test_density_falls_with_distance():
    scene = _box_on_floor((0.0, 0.0, 1.5))
    scan = scan_scene(scene, np.random.default_rng(0), SensorConfig(num_points=50_000, noise=0.0)).scan
    floor = scan.xyz[scan.semantic == 0]
    r = np.linalg.norm(floor[:, :2], axis=1)
    near = ((r > 0.6) & (r < 1.0)).sum() / (np.pi * (1.0**2 - 0.6**2))
    far = ((r > 2.4) & (r < 2.8)).sum() / (np.pi * (2.8**2 - 2.4**2))
    assert near > 3 * far


def test_rooms_have_the_expected_parts():
    names = set()
    for index in range(4):
        rendered = render("indoor", seed=1, index=index, sensor_config=SensorConfig(num_points=2000))
        names |= {o.cls for o in rendered.scene.objects}
        walls = [o for o in rendered.scene.objects if o.cls == "wall"]
        assert len(walls) == 4
    assert {"wall", "floor", "door", "chair", "object"} <= names
    assert len(names) >= 12


def test_tabletop_objects_touch_and_stack():
    touching = stacked = 0
    for index in range(4):
        scene = render("tabletop", seed=2, index=index, sensor_config=SensorConfig(num_points=2000)).scene
        items = [o for o in scene.objects if o.cls not in ("floor", "table")]
        assert 5 <= len(items) <= 25
        support = max((o.mesh.vertices[:, 2].max() for o in scene.objects if o.cls == "table"), default=0.0)
        lo = np.array([o.mesh.vertices.min(0) for o in items])
        hi = np.array([o.mesh.vertices.max(0) for o in items])
        stacked += int((lo[:, 2] > support + 0.01).sum())
        gap = np.maximum(lo[:, None, :2] - hi[None, :, :2], lo[None, :, :2] - hi[:, None, :2]).max(-1)
        touching += int(((gap > -0.01) & (gap < 0.003)).sum())
    assert stacked >= 1 and touching >= 2


def test_generate_scans_and_errors():
    scans = list(generate_scans("tabletop", 3, seed=4, num_points=1000))
    assert len(scans) == 3 and all(s.num_points == 1000 for s in scans)
    assert scans[0].class_names == list(TABLETOP_CLASSES)
    with pytest.raises(UsageError, match="outdoor"):
        generate_scan("outdoor")


def test_stuff_to_background(indoor):
    scan = stuff_to_background(indoor.scan, INDOOR_STUFF)
    stuff_ids = [INDOOR_CLASSES.index(n) for n in INDOOR_STUFF]
    is_stuff = np.isin(scan.semantic, stuff_ids)
    assert (scan.instance[is_stuff] == 0).all() and (scan.instance[~is_stuff] > 0).all()
    ids = np.unique(scan.instance[~is_stuff])
    np.testing.assert_array_equal(ids, np.arange(1, len(ids) + 1))


def _surface_samples(mesh, count: int, rng: np.random.Generator) -> np.ndarray:
    """Area-weighted random points on a mesh's triangles."""
    areas = triangle_areas(mesh)
    tri = mesh.vertices[mesh.triangles[rng.choice(len(areas), count, p=areas / areas.sum())]]
    u, v = rng.random((2, count, 1))
    flip = (u + v) > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    return tri[:, 0] + u * (tri[:, 1] - tri[:, 0]) + v * (tri[:, 2] - tri[:, 0])


def _boxes(mesh) -> list[np.ndarray]:
    """The box parts of a merged mesh (components of 8 vertices), as their 8 corners in box order."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    t = mesh.triangles
    n = len(mesh.vertices)
    graph = coo_matrix((np.ones(t.size), (np.repeat(t[:, 0], 3), t.ravel())), shape=(n, n))
    _, comp = connected_components(graph, directed=False)
    out = []
    for c in np.unique(comp):
        idx = np.flatnonzero(comp == c)
        if len(idx) == 8:
            out.append(mesh.vertices[idx])
    return out


def _inside_box(points: np.ndarray, corners: np.ndarray, margin: float) -> np.ndarray:
    rel = points - corners[0]
    inside = np.ones(len(points), bool)
    for k in (1, 2, 4):  # box corner order: index = x + 2 y + 4 z
        axis = corners[k] - corners[0]
        length = np.linalg.norm(axis)
        proj = rel @ (axis / length)
        inside &= (proj > margin) & (proj < length - margin)
    return inside


@pytest.mark.parametrize("index,options", [(1, {}), (2, {}), (2, {"clutter": 2.0})])
def test_room_objects_do_not_interpenetrate_and_some_touch(index, options):
    scene = render("indoor", seed=9, index=index, sensor_config=SensorConfig(num_points=1000), **options).scene
    if options:
        assert sum(o.cls is None for o in scene.objects) >= 5
    rng = np.random.default_rng(0)
    samples = [_surface_samples(o.mesh, 1000, rng) for o in scene.objects]
    points, owner = np.concatenate(samples), np.repeat(np.arange(len(samples)), 1000)
    stuff = {"wall", "floor", "ceiling"}
    touching = 0
    for j, other in enumerate(scene.objects):
        for corners in _boxes(other.mesh):
            hit = _inside_box(points, corners, 3e-3) & (owner != j)
            assert not hit.any(), f"{scene.objects[owner[hit][0]].cls} reaches into {other.cls} at {points[hit][0]}"
        if other.cls in stuff:
            continue
        rs = o3d.t.geometry.RaycastingScene()
        rs.add_triangles(other.mesh.vertices.astype(np.float32), other.mesh.triangles.astype(np.uint32))
        dist = rs.compute_distance(points.astype(np.float32)).numpy()
        near = np.unique(owner[(dist < 3e-3) & (owner != j)])
        touching += sum(scene.objects[i].cls not in stuff for i in near)
    assert touching >= 2  # each touching pair counts twice


def test_room_themes_hold_their_signature_pieces():
    from icm3d_cli.data.rooms import THEMES

    for name, theme in THEMES.items():
        scene = render("indoor", seed=1, index=0, sensor_config=SensorConfig(num_points=500), theme=name).scene
        assert set(theme.required) <= {o.cls for o in scene.objects}, name


def test_matched_colours_share_a_colour_per_palette_and_zero_changes_nothing():
    from icm3d_cli.data.rooms import MATERIAL, RoomColours

    plain = render("indoor", seed=5, index=2, sensor_config=EXACT)
    zero = render("indoor", seed=5, index=2, sensor_config=EXACT, matched_colours=0.0)
    for name in ("xyz", "rgb", "instance"):
        np.testing.assert_array_equal(getattr(plain.scan, name), getattr(zero.scan, name))

    # every palette matched: all objects of one material within a few units of one colour
    rooms = [render("indoor", seed=5, index=i, sensor_config=EXACT, matched_colours=1.0).scene for i in range(3)]
    spreads = []
    for scene in rooms:
        by_material: dict[str, list[np.ndarray]] = {}
        for o in scene.objects:
            if o.cls in MATERIAL:
                by_material.setdefault(MATERIAL[o.cls], []).append(o.colour)
        spreads += [np.ptp(np.stack(c), axis=0).max() for c in by_material.values() if len(c) > 1]
    assert spreads and max(spreads) < 40  # noise sd 4 per object; per-object jitter is sd 18

    # per-object colours (the default) do differ within a material
    rng = np.random.default_rng(0)
    own = RoomColours(rng)
    assert np.ptp(np.stack([own("wood") for _ in range(8)]), axis=0).max() > 40
    with pytest.raises(ValueError, match="matched_colours"):
        RoomColours(rng, 1.5)


def test_clutter_adds_unlabelled_instances_on_their_surfaces_and_zero_changes_nothing():
    """``clutter``: objects of no class (semantic -1), each still an instance of its own, whose
    points lie on their own surfaces; labelled objects keep their classes; 0 draws nothing."""
    plain = render("indoor", seed=5, index=2, sensor_config=EXACT)
    zero = render("indoor", seed=5, index=2, sensor_config=EXACT, clutter=0.0)
    for name in ("xyz", "rgb", "semantic", "instance"):
        np.testing.assert_array_equal(getattr(plain.scan, name), getattr(zero.scan, name))

    rendered = render("indoor", seed=5, index=2, sensor_config=EXACT, clutter=2.0)
    scan, scene = rendered.scan, rendered.scene
    class_of = {name: i for i, name in enumerate(scene.class_names)}
    unlabelled = [i for i, o in enumerate(scene.objects) if o.cls is None]
    seen = [i for i in unlabelled if rendered.instance_of_object[i] > 0]
    assert len(seen) >= 5
    for i, obj in enumerate(scene.objects):
        inst = rendered.instance_of_object[i]
        if inst == 0:
            continue
        mine = scan.instance == inst
        assert np.all(scan.semantic[mine] == (-1 if obj.cls is None else class_of[obj.cls]))
        if obj.cls is None:
            rs = o3d.t.geometry.RaycastingScene()
            rs.add_triangles(obj.mesh.vertices.astype(np.float32), obj.mesh.triangles.astype(np.uint32))
            assert rs.compute_distance(scan.xyz[mine]).numpy().max() < 2e-3
    ids = np.unique(scan.instance)
    np.testing.assert_array_equal(ids, np.arange(1, len(ids) + 1))
    assert 0 < (scan.semantic < 0).mean() < 0.5


def test_blob_mesh_stands_on_the_floor_at_its_size():
    from icm3d_cli.data.clutter import blob_mesh

    mesh = blob_mesh(np.random.default_rng(3), radius=0.2, height=0.15)
    lo, hi = mesh.bounds
    np.testing.assert_allclose([lo[2], hi[2]], [0.0, 0.15], atol=1e-9)
    np.testing.assert_allclose(hi[:2] - lo[:2], [0.4, 0.4], atol=1e-9)
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, [0.0, 0.0], atol=1e-9)
    # closed: every ray from a point inside leaves through the surface
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(mesh.vertices.astype(np.float32), mesh.triangles.astype(np.uint32))
    directions = np.random.default_rng(0).normal(size=(500, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    rays = np.c_[np.tile([0.0, 0.0, 0.075], (500, 1)), directions].astype(np.float32)
    assert np.isfinite(rs.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy()).all()


def test_partial_height_cuts_a_scan_at_a_height_varying_over_the_room_and_zero_changes_nothing():
    """``partial_height=1``: every room's scan is cut at a height that varies smoothly over the
    floor plan (wall tops spread along the walls; at least 0.8 m; its points are the uncut scan's
    points below the cut, instances renumbered over the objects left); ``0`` draws nothing, so
    the scan is the default one; a probability above 1 is refused."""
    from dataclasses import replace

    from icm3d_cli.data.synthetic import MIN_COVERAGE, coverage_height

    plain = render("indoor", seed=5, index=2, sensor_config=EXACT)
    zero = render("indoor", seed=5, index=2, sensor_config=replace(EXACT, partial_height=0.0))
    for name in ("xyz", "rgb", "instance", "semantic"):
        np.testing.assert_array_equal(getattr(plain.scan, name), getattr(zero.scan, name))
    for index in (2, 3):
        full = render("indoor", seed=5, index=index, sensor_config=EXACT).scan
        cut = render("indoor", seed=5, index=index, sensor_config=replace(EXACT, partial_height=1.0)).scan
        assert MIN_COVERAGE < cut.xyz[:, 2].max() and cut.num_points < full.num_points
        # a subsequence of the uncut scan's rows, with their labels
        rows = {tuple(p): k for k, p in enumerate(full.xyz.tolist())}
        picked = np.array([rows[tuple(p)] for p in cut.xyz.tolist()])
        assert np.all(np.diff(picked) > 0)
        np.testing.assert_array_equal(cut.semantic, full.semantic[picked])
        kept = np.zeros(full.num_points, bool)
        kept[picked] = True
        assert full.xyz[~kept, 2].min() > MIN_COVERAGE - 1e-6  # nothing below the lowest cut is lost
        ids = np.unique(cut.instance)
        np.testing.assert_array_equal(ids[ids > 0], np.arange(1, (ids > 0).sum() + 1))  # consecutive
        pairs = np.unique(np.stack([cut.instance, full.instance[picked]], axis=1), axis=0)
        assert len(pairs) == len(np.unique(cut.instance)) == len(np.unique(full.instance[picked]))
        wall = cut.semantic == cut.class_names.index("wall")
        cells = np.floor(cut.xyz[wall, :2] / 0.5).astype(int)
        tops = [cut.xyz[wall][(cells == c).all(axis=1), 2].max() for c in np.unique(cells, axis=0)]
        assert np.quantile(tops, 0.9) - np.quantile(tops, 0.1) > 0.2  # wall tops vary along the walls
    xy = np.random.default_rng(0).uniform(0, 6, (5000, 2))
    h = coverage_height(xy, np.random.default_rng(1))
    near = np.linalg.norm(xy[:, None] - xy[None], axis=-1) < 0.05
    i, j = np.nonzero(np.triu(near, 1))
    assert h.min() >= MIN_COVERAGE and np.abs(h[i] - h[j]).max() < 0.3  # smooth over the floor plan
    with pytest.raises(ValueError, match="partial_height"):
        SensorConfig(partial_height=1.5)
