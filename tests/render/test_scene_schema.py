"""Scene files: built-in scenes, validation errors naming the dotted key, overrides,
placement by distance and bounding boxes (analytic geometry, no renderer)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optisim.errors import ConfigError, OptisimError
from optisim.render.scene import (
    Box,
    Cylinder,
    Plane,
    Sphere,
    builtin_scenes,
    load_scene,
    scene_from_dict,
)


def test_builtin_scenes_load():
    assert {"wall", "clutter", "box_obstacle", "cylinders"} <= set(builtin_scenes())
    for name in builtin_scenes():
        scene = load_scene(name)
        assert scene.name == name and scene.description and scene.all_objects


def test_wall_faces_the_camera_at_its_distance_and_fills_the_view():
    wall = load_scene("wall", ["objects.wall.distance=2.5"]).all_objects["wall"]
    assert isinstance(wall, Plane)
    lo, hi = wall.bounds()
    assert lo[2] == pytest.approx(2.5) and hi[2] == pytest.approx(2.5)
    # Full-size camera: 21.3 x 12.0 degrees; the wall must cover it with margin.
    assert hi[0] > 2.5 * math.tan(math.radians(21.3 / 2)) * 2
    assert hi[1] > 2.5 * math.tan(math.radians(12.0 / 2)) * 2


@pytest.mark.parametrize("distance", [0.5, 1.0, 2.5])
def test_box_obstacle_distance_override_moves_its_front_face(distance):
    scene = load_scene("box_obstacle", [f"objects.box.distance={distance}"])
    box = scene.all_objects["box"]
    assert isinstance(box, Box) and box.texture is not None
    assert all(1.15 <= s <= 1.28 for s in box.size)
    lo, hi = box.bounds()
    assert lo[2] == pytest.approx(distance)
    assert hi[2] == pytest.approx(distance + box.size[2])
    np.testing.assert_allclose((lo[:2] + hi[:2]) / 2, 0.0, atol=1e-12)  # centred on the optical axis
    assert scene.depth_range() == pytest.approx((distance, distance + box.size[2]))


def test_distance_of_a_turned_box_is_its_nearest_edge_on_the_axis():
    # A unit cube turned 45 degrees about the vertical meets the axis with a vertical edge,
    # half a face diagonal in front of its centre.
    box = Box(distance=1.0, size=(1.0, 1.0, 1.0), rotation=(0.0, 45.0, 0.0))
    assert box.position[2] == pytest.approx(1.0 + math.sqrt(0.5))
    assert box.bounds()[0][2] == pytest.approx(1.0)


def test_distance_of_round_objects():
    assert Sphere(distance=2.0, radius=0.3).position[2] == pytest.approx(2.3)
    assert Cylinder(distance=2.0, radius=0.2, height=1.0).position[2] == pytest.approx(2.2)  # vertical: side
    assert Cylinder(distance=2.0, radius=0.2, height=1.0, axis=(0, 0, 1)).position[2] == pytest.approx(2.5)  # cap


def test_slanted_plane_depth_extent():
    tilt = math.radians(30)
    plane = Plane(distance=1.0, normal=(math.sin(tilt), 0.0, -math.cos(tilt)), size=(2.0, 1.0))
    lo, hi = plane.bounds()
    assert hi[2] - lo[2] == pytest.approx(2.0 * math.sin(tilt))
    assert (lo[2] + hi[2]) / 2 == pytest.approx(1.0)
    assert hi[1] - lo[1] == pytest.approx(1.0)  # the height stays vertical


def test_cylinder_bounds_for_a_tilted_axis():
    axis = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    cyl = Cylinder(center=(0, 0, 2), radius=0.1, height=1.0, axis=tuple(axis))
    lo, hi = cyl.bounds()
    # Along x (and y): the axis contributes h/2 cos 45, the rim r sin 45; along z just r.
    expected = np.array([0.5 * axis[0] + 0.1 * axis[0], 0.5 * axis[1] + 0.1 * axis[1], 0.1])
    np.testing.assert_allclose(hi - [0, 0, 2], expected, atol=1e-12)


def _scene_file(tmp_path, text):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


BOX = '[objects.box]\ntype = "box"\ndistance = 1.0\n'


@pytest.mark.parametrize(
    ("text", "overrides", "fragment"),
    [
        (BOX + "colour = 0.3\n", [], "objects.box.colour: unknown key"),
        (BOX, ["objects.box.size=[1, -2, 1]"], "objects.box.size: must be positive"),
        (BOX, ['objects.box.size="big"'], "objects.box.size: expected an array"),
        (BOX, ["objects.box.distance=-1"], "objects.box.distance: must be positive"),
        (BOX, ["objects.box.albedo=1.5"], "objects.box.albedo: must be a reflectance"),
        (BOX, ["objects.box.center=[0, 0, 2]"], "objects.box.distance: give either center or distance"),
        (BOX, ["objects.box.type=cone"], "objects.box.type: must be one of"),
        (BOX, ["objects.bx.distance=2"], "objects.bx.type: must be one of"),
        (BOX, ["objects.box.texture.sede=3"], "objects.box.texture.sede: unknown key"),
        (BOX, ["objects.box.texture.scale=0"], "objects.box.texture.scale: must be a positive size"),
        (BOX, ["objects.box.albedo=0.3", "objects.box.texture.seed=1"], "objects.box.albedo: give either albedo or texture"),
        ('[objects.ball]\ntype = "sphere"\nradius = 0.1\n', [], "objects.ball.center: missing"),
        ('[objects.ball]\ntype = "sphere"\ncenter = [0, 0, 1]\nradius = -0.1\n', [], "objects.ball.radius: must be positive"),
        ('[objects.pole]\ntype = "cylinder"\ndistance = 1\nheight = "tall"\n', [], "objects.pole.height: expected a number"),
        ('[objects.w]\ntype = "plane"\ndistance = 1\nnormal = [0, 0, 0]\n', [], "objects.w.normal: must not be the zero vector"),
        ('[objects.rock]\ntype = "mesh"\nfile = "nowhere.obj"\n', [], "objects.rock.file: no such file"),
        ('[objects.rock]\ntype = "mesh"\nfile = "scene.toml"\n', [], "objects.rock.file: cannot read the mesh"),
        ("[objects]\nbox = 3\n", [], "objects.box: expected a table"),
        (BOX + "[clutter]\ncount = -1\n", [], "clutter.count: must be non-negative"),
        (BOX + "[clutter]\ndepth_range = [0.3, 0.31]\n", [], "clutter.depth_range: too shallow"),
        (BOX + "[corridor]\nhalf_width = 0.05\n", [], "corridor.half_width"),
        ('descripton = "typo"\n' + BOX, [], "descripton: unknown key"),
    ],
)
def test_scene_errors_are_one_line_and_name_the_key(tmp_path, text, overrides, fragment):
    path = _scene_file(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_scene(path, overrides)
    message = str(info.value)
    assert fragment in message, message
    assert message.startswith(str(path)) and "\n" not in message


def test_invalid_toml_and_unknown_names_are_one_line_errors(tmp_path):
    with pytest.raises(OptisimError, match="invalid TOML"):
        load_scene(_scene_file(tmp_path, "[objects.box\n"))
    with pytest.raises(OptisimError, match="not a built-in scene .*wall") as info:
        load_scene("wal")
    assert "\n" not in str(info.value)


def test_generated_names_cannot_be_taken():
    with pytest.raises(ConfigError, match="objects.clutter_00: the name is taken"):
        scene_from_dict({"objects": {"clutter_00": {"type": "sphere", "distance": 1.0}}, "clutter": {"count": 2}})


def test_mesh_paths_are_relative_to_the_scene_file(tmp_path):
    import trimesh

    (tmp_path / "meshes").mkdir()
    trimesh.creation.box(extents=(1, 1, 1)).export(tmp_path / "meshes" / "cube.stl")
    path = _scene_file(tmp_path, '[objects.rock]\ntype = "mesh"\nfile = "meshes/cube.stl"\ntranslate = [0, 0, 3]\n')
    rock = load_scene(path).all_objects["rock"]
    np.testing.assert_allclose(rock.bounds()[0], [-0.5, -0.5, 2.5])
