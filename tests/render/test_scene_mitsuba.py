"""Scene shapes in Mitsuba: rays cast from the lens centre land where the scene file
says, bounding boxes agree with the analytic geometry, meshes land where their
transform puts them, textures reach the BSDF; mono and RGB variants."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optisim.errors import OptisimError
from optisim.render.scene import (
    Box,
    Cylinder,
    Plane,
    Scene,
    Sphere,
    TextureConfig,
    load_scene,
    object_shapes,
    scene_from_dict,
    scene_shapes,
)
from optisim.render.variant import use_variant

mi = pytest.importorskip("mitsuba")


@pytest.fixture(scope="module", autouse=True)
def mono_variant():
    previous = mi.variant()
    try:
        use_variant("llvm")
    except OptisimError as err:
        pytest.skip(f"llvm_ad_mono unavailable: {err}")
    yield
    if previous is not None:
        mi.set_variant(previous)


def build(scene: Scene):
    return mi.load_dict({"type": "scene", **scene_shapes(scene)})


def cast(world, origin, direction):
    """Nearest hit of one ray: (distance t, or inf for a miss; the surface interaction,
    valid while ``world`` lives)."""
    direction = np.asarray(direction, dtype=np.float64)
    ray = mi.Ray3f(mi.Point3f(*map(float, origin)), mi.Vector3f(*map(float, direction / np.linalg.norm(direction))))
    si = world.ray_intersect(ray)
    valid = bool(np.asarray(si.is_valid()).ravel()[0])
    t = float(np.asarray(si.t).ravel()[0])
    return (t if valid else math.inf), si


def on_axis_distance(scene: Scene) -> float:
    return cast(build(scene), (0, 0, 0), (0, 0, 1))[0]


@pytest.mark.parametrize("distance", [0.5, 1.0, 2.5])
def test_box_obstacle_front_face_is_at_the_distance(distance):
    scene = load_scene("box_obstacle", [f"objects.box.distance={distance}"])
    assert on_axis_distance(scene) == pytest.approx(distance, abs=1e-5)


@pytest.mark.parametrize(
    "obj",
    [
        Box(distance=1.3, size=(1.0, 0.8, 0.6), rotation=(10.0, 35.0, -20.0)),
        Plane(distance=0.9, normal=(0.4, -0.3, -1.0), size=(1.0, 1.0), rotation=15.0),
        Sphere(distance=2.0, radius=0.25),
        Cylinder(distance=1.7, radius=0.15, height=1.0),
        Cylinder(distance=1.1, radius=0.2, height=0.5, axis=(0.0, 0.3, 1.0)),  # hits the front cap
    ],
    ids=["turned box", "slanted plane", "sphere", "pillar", "cylinder end-on"],
)
def test_every_object_placed_by_distance_meets_the_optical_axis_there(obj):
    world = build(Scene(objects={"it": obj}))  # keep the scene alive while reading the hit
    t, si = cast(world, (0, 0, 0), (0, 0, 1))
    assert t == pytest.approx(obj.distance, abs=1e-5)
    assert np.asarray(si.n).ravel()[2] < 0  # the surface faces the camera: normals point outwards


def test_off_axis_centres_land_in_the_world_frame():
    # y is down: a sphere at y = -0.4 is above the axis.
    scene = Scene(objects={"ball": Sphere(center=(0.3, -0.4, 2.0), radius=0.2)})
    world = build(scene)
    centre = np.array([0.3, -0.4, 2.0])
    assert cast(world, (0, 0, 0), centre)[0] == pytest.approx(np.linalg.norm(centre) - 0.2, abs=1e-5)
    assert cast(world, (0, 0, 0), (0, 0, 1))[0] == math.inf
    # A plane lying on the floor 0.5 m below the camera (normal pointing up, -y).
    floor = Scene(objects={"floor": Plane(center=(0.0, 0.5, 2.0), normal=(0.0, -1.0, 0.0), size=(2.0, 2.0))})
    down = np.array([0.0, 0.5, 2.0])
    assert cast(build(floor), (0, 0, 0), down)[0] == pytest.approx(np.linalg.norm(down), abs=1e-5)


def mitsuba_bounds(name, obj):
    shapes = object_shapes(name, obj)
    world = mi.load_dict({"type": "scene", **shapes})
    boxes = [shape.bbox() for shape in world.shapes()]
    lo = np.min([np.asarray(b.min).ravel() for b in boxes], axis=0)
    hi = np.max([np.asarray(b.max).ravel() for b in boxes], axis=0)
    return lo, hi


def test_analytic_bounds_agree_with_mitsuba():
    scene = load_scene("clutter", ["clutter.count=16"])
    for name, obj in scene.all_objects.items():
        lo, hi = mitsuba_bounds(name, obj)
        expected_lo, expected_hi = obj.bounds()
        np.testing.assert_allclose(lo, expected_lo, atol=2e-4, err_msg=name)
        np.testing.assert_allclose(hi, expected_hi, atol=2e-4, err_msg=name)


@pytest.mark.parametrize("suffix", ["obj", "ply", "stl"])
def test_mesh_lands_where_its_transform_says(tmp_path, suffix):
    import trimesh

    # A 10 x 20 x 30 cm box in a file in centimetres, its corner at the origin.
    mesh = trimesh.creation.box(extents=(10.0, 20.0, 30.0))
    mesh.apply_translation((5.0, 10.0, 15.0))
    mesh.export(tmp_path / f"block.{suffix}")
    (tmp_path / "scene.toml").write_text(
        f'[objects.block]\ntype = "mesh"\nfile = "block.{suffix}"\nunits = "cm"\nscale = 2.0\n'
        "rotate = [0, 90, 0]\ntranslate = [0.1, -0.2, 1.5]\n"
    )
    scene = load_scene(tmp_path / "scene.toml")
    block = scene.all_objects["block"]
    # Scaled to 0.2 x 0.4 x 0.6 m on [0, 0.2] x [0, 0.4] x [0, 0.6]; 90 degrees about y
    # sends (x, y, z) to (z, y, -x); then translated.
    expected_lo = np.array([0.0, 0.0, -0.2]) + [0.1, -0.2, 1.5]
    expected_hi = np.array([0.6, 0.4, 0.0]) + [0.1, -0.2, 1.5]
    lo, hi = mitsuba_bounds("block", block)
    np.testing.assert_allclose(lo, expected_lo, atol=1e-5)
    np.testing.assert_allclose(hi, expected_hi, atol=1e-5)
    np.testing.assert_allclose(block.bounds()[0], expected_lo, atol=1e-9)
    # A ray into its front face (z = 1.3) through the middle of the face.
    world = build(scene)
    target = np.array([0.4, 0.0, 1.3])
    assert cast(world, (0, 0, 0), target)[0] == pytest.approx(np.linalg.norm(target), abs=1e-5)


def reflectance(si) -> np.ndarray:
    return np.asarray(si.bsdf().eval_diffuse_reflectance(si)).ravel()


def test_constant_albedo_and_texture_reach_the_bsdf():
    spec = TextureConfig(seed=9, moss_fraction=0.4)
    scene = scene_from_dict({
        "objects": {
            "grey": {"type": "plane", "center": [-0.6, 0, 2], "size": [1.0, 1.0], "albedo": 0.37},
            "rock": {"type": "plane", "center": [0.6, 0, 2], "size": [1.0, 1.0],
                     "texture": {"seed": 9, "moss_fraction": 0.4}},
        }
    })
    world = build(scene)
    _, si = cast(world, (0, 0, 0), (-0.6, 0.1, 2.0))
    assert reflectance(si)[0] == pytest.approx(0.37, abs=1e-6)
    x, y = np.meshgrid(np.linspace(0.2, 1.0, 25), np.linspace(-0.4, 0.4, 5))
    directions = np.stack([x.ravel(), y.ravel(), np.full(x.size, 2.0)])
    directions /= np.linalg.norm(directions, axis=0)
    ray = mi.Ray3f(mi.Point3f(0.0, 0.0, 0.0), mi.Vector3f(*(mi.Float(d.astype(np.float32)) for d in directions)))
    si = world.ray_intersect(ray)
    assert np.asarray(si.is_valid()).all()
    values = np.asarray(si.bsdf().eval_diffuse_reflectance(si)).ravel()
    assert values.size == x.size
    lo, hi = spec.albedo_range
    assert values.min() >= lo - 1e-6 and values.max() <= hi + 1e-6
    assert values.std() > 0.03  # it is the texture, not a constant
    assert (values > 0.375).any() and (values < 0.35).any()  # both moss and rock seen


def test_rgb_variant_gives_grey_reflectance():
    mi.set_variant("scalar_rgb")
    try:
        scene = load_scene("box_obstacle", ["objects.box.distance=1.5"])
        world = build(scene)
        t, si = cast(world, (0, 0, 0), (0.1, 0.05, 1.0))
        assert t == pytest.approx(1.5 * math.sqrt(1 + 0.1**2 + 0.05**2), abs=1e-5)
        rgb = reflectance(si)
        assert rgb.shape == (3,) and np.allclose(rgb, rgb[0]) and 0.2 <= rgb[0] <= 0.6
    finally:
        use_variant("llvm")
