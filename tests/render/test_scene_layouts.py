"""Seeded layouts: clutter in the field of view and depth range, a corridor of pillars
with a clear flight path; deterministic per seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from optisim.config import CameraConfig
from optisim.render.scene import (
    Box,
    ClutterConfig,
    CorridorConfig,
    Cylinder,
    Plane,
    Sphere,
    generate_clutter,
    generate_corridor,
    load_scene,
)


def test_clutter_is_deterministic_per_seed_and_differs_across_seeds():
    spec = ClutterConfig(count=8)
    assert generate_clutter(spec, seed=5) == generate_clutter(spec, seed=5)
    assert generate_clutter(spec, seed=5) != generate_clutter(spec, seed=6)
    assert generate_clutter(spec) == generate_clutter(ClutterConfig(count=8, seed=0), seed=0)
    scene = load_scene("clutter")
    assert scene.with_seed(3).all_objects == load_scene("clutter", ["clutter.seed=3"]).all_objects
    assert scene.with_seed(3).all_objects != scene.all_objects


@pytest.mark.parametrize("seed", range(4))
def test_clutter_lies_within_the_depth_range_and_the_field_of_view(seed):
    spec = ClutterConfig(count=40, depth_range=(0.3, 3.0))
    objects = generate_clutter(spec, seed)
    assert len(objects) == 40
    camera = CameraConfig.preset("full")
    half_h, half_v = (math.tan(a / 2) for a in camera.field_of_view)
    for obj in objects.values():
        lo, hi = obj.bounds()
        assert 0.3 - 1e-9 <= lo[2] and hi[2] <= 3.0 + 1e-9
        x, y, z = obj.position
        assert abs(x / z) <= half_h * 1.001 and abs(y / z) <= half_v * 1.001  # projects into the image
        assert obj.texture is not None
    depths = [obj.position[2] for obj in objects.values()]
    assert min(depths) < 1.0 and max(depths) > 2.0  # spread over the range
    assert {type(o) for o in objects.values()} == {Box, Cylinder, Sphere, Plane}
    assert len({o.texture.seed for o in objects.values()}) == 40


def test_clutter_kinds_and_sizes_follow_the_config():
    spec = ClutterConfig(count=20, kinds={"plane": 1.0, "sphere": 0.0}, size=(0.2, 0.2), max_tilt=30.0)
    objects = generate_clutter(spec, 1)
    assert all(isinstance(o, Plane) for o in objects.values())
    tan_h = spec.tan_half_fov[0]
    for plane in objects.values():
        half_diagonal = math.hypot(*plane.size) / 2
        assert half_diagonal == pytest.approx(0.2 * plane.position[2] * tan_h)
        normal = np.asarray(plane.normal) / np.linalg.norm(plane.normal)
        assert math.degrees(math.acos(-normal[2])) <= 30.0 + 1e-9  # slant within max_tilt, facing the camera


def test_corridor_rows_leave_a_clear_flight_path():
    spec = CorridorConfig(count=6, half_width=0.4, jitter=0.1, radius=(0.05, 0.1))
    pillars = generate_corridor(spec, seed=2)
    assert len(pillars) == 12 and pillars == generate_corridor(spec, seed=2)
    assert pillars != generate_corridor(spec, seed=3)
    for name, pillar in pillars.items():
        x = pillar.position[0]
        assert (x < 0) == name.startswith("pillar_L")
        assert abs(x) - pillar.radius >= 0.4 - 0.1 - 0.1 - 1e-12  # the axis stays clear
        np.testing.assert_allclose(pillar.unit_axis, [0, 1, 0])
    for row in "LR":
        z = [p.position[2] for n, p in pillars.items() if n.startswith(f"pillar_{row}")]
        assert np.all(np.diff(z) > 0)  # jitter never reorders a row
    left = sorted(p.position[2] for n, p in pillars.items() if n.startswith("pillar_L"))
    right = sorted(p.position[2] for n, p in pillars.items() if n.startswith("pillar_R"))
    assert np.mean(np.subtract(right, left)) == pytest.approx(spec.spacing / 2, abs=0.1)  # staggered


def test_cylinders_scene_is_a_corridor_ahead_of_the_camera():
    scene = load_scene("cylinders")
    near, far = scene.depth_range()
    assert 0.5 < near < 1.5 and far > 7.0
    assert all(isinstance(o, Cylinder) for o in scene.all_objects.values())
