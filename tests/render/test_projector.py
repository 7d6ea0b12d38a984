"""The dot projector: Poisson-disk pattern statistics, texture, and where dots land."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from optisim.config import CameraConfig
from optisim.errors import ConfigError
from optisim.motion import Rig
from optisim.render.frame import RenderConfig, scene_renderer
from optisim.render.projector import ProjectorConfig, dot_directions, dot_texture, poisson_disk
from optisim.render.scene import scene_from_dict
from optisim.render.variant import use_variant


def test_poisson_disk_spacing_and_coverage():
    rng = np.random.default_rng(0)
    points = poisson_disk(1.0, 0.6, 0.03, rng)
    nearest, _ = cKDTree(points).query(points, k=2)
    assert nearest[:, 1].min() >= 0.03
    # Bridson's sampler is maximal: no gap can hold another point, so every point of the
    # domain is within 2 r of a sample (test on a grid)
    grid = np.stack(np.meshgrid(np.linspace(0, 1, 101), np.linspace(0, 0.6, 61)), -1).reshape(-1, 2)
    gap, _ = cKDTree(points).query(grid)
    assert gap.max() < 2 * 0.03
    # and the density is that of a blue-noise packing: 0.5-0.8 points per r^2
    density = len(points) * 0.03**2 / 0.6
    assert 0.5 < density < 0.8


def test_pattern_is_seeded():
    a = dot_directions(ProjectorConfig(seed=1))
    b = dot_directions(ProjectorConfig(seed=1))
    c = dot_directions(ProjectorConfig(seed=2))
    assert np.array_equal(a, b)
    assert len(c) != len(a) or not np.allclose(a, c)
    subset = dot_directions(ProjectorConfig(seed=1, dot_count=50))
    assert len(subset) == 50
    assert all(np.any(np.all(np.isclose(a, p), axis=1)) for p in subset)


def test_texture_holds_every_dot_with_its_area():
    config = ProjectorConfig(texture_width=1024, dot_size=0.004)
    texture = dot_texture(config)
    w, h = config.texture_size
    assert texture.shape == (h, w)
    hx, hy = config.half_extent
    assert h / w == pytest.approx(hy / hx, abs=1 / w)
    texel = 2 * hx / w
    dots = dot_directions(config)
    inside = np.all(np.abs(dots) < [hx - 0.004, hy - 0.004], axis=1)
    dot_area = math.pi * (0.002 / texel) ** 2
    # area of the pattern in texels: every interior dot counted once (they never overlap)
    assert texture.sum() == pytest.approx(dot_area * len(dots), rel=0.05)
    assert inside.sum() > 0.8 * len(dots)
    assert texture.max() == pytest.approx(1.0) and texture.min() == 0.0


def loop_dot_texture(config: ProjectorConfig, supersample: int = 4) -> np.ndarray:
    """The texture rasterised one dot at a time: the independent reference of :func:`dot_texture`."""
    width, height = config.texture_size
    hx, hy = config.half_extent
    texel = 2 * hx / width
    radius = config.dot_size / 2
    texture = np.zeros((height, width), dtype=np.float64)
    reach = int(math.ceil(radius / texel)) + 1
    k = supersample
    sub = (np.arange(k) + 0.5) / k
    for x, y in dot_directions(config):
        cx, cy = (x + hx) / texel, (y + hy) / texel
        i0, j0 = int(cy) - reach, int(cx) - reach
        rows = np.arange(max(i0, 0), min(i0 + 2 * reach + 1, height))
        cols = np.arange(max(j0, 0), min(j0 + 2 * reach + 1, width))
        if rows.size == 0 or cols.size == 0:
            continue
        sy = (rows[:, None] + sub[None, :]).ravel()
        sx = (cols[:, None] + sub[None, :]).ravel()
        inside = ((sx[None, :] - cx) ** 2 + (sy[:, None] - cy) ** 2) * texel**2 <= radius**2
        coverage = inside.reshape(rows.size, k, cols.size, k).mean(axis=(1, 3))
        texture[np.ix_(rows, cols)] = np.maximum(texture[np.ix_(rows, cols)], coverage)
    return texture.astype(np.float32)


@pytest.mark.parametrize("config, supersample", [
    (ProjectorConfig(), 4),
    (ProjectorConfig(texture_width=16, min_spacing=0.05, dot_size=0.1), 4),  # dots wider than texels, clipped
    (ProjectorConfig(texture_width=64, min_spacing=0.03), 3),
    (ProjectorConfig(texture_width=1024, dot_size=0.004), 4),
    (ProjectorConfig(dot_size=0.011), 4),  # several batches; neighbouring dots' stamps overlap
    (ProjectorConfig(texture_width=512, dot_size=0.02), 4),  # dots wider than their spacing: they overlap
    (ProjectorConfig(dot_count=300, dot_size=0.003, field_of_view=(60.0, 20.0), seed=3), 1),
])
def test_texture_is_the_dot_by_dot_rasterisation(config, supersample):
    texture = dot_texture(config, supersample)
    reference = loop_dot_texture(config, supersample)
    assert texture.dtype == np.float32 and texture.shape == reference.shape
    assert np.array_equal(texture, reference)
    assert not texture.flags.writeable


@pytest.mark.parametrize("table, key", [({"min_spacing": 0}, "min_spacing"), ({"field_of_view": [200, 20]},
                                         "field_of_view"), ({"dot_size": -1}, "dot_size")])
def test_bad_projector_values_name_the_key(table, key):
    from optisim.config import from_dict

    with pytest.raises(ConfigError, match=key):
        from_dict(ProjectorConfig, table)


def test_dots_land_where_the_geometry_says():
    """With the projector at the lens centre, a dot in direction (x, y, 1) appears at
    pixel (W/2 + x v / p, H/2 + y v / p): orientation and scale of the projector frame."""
    use_variant("llvm")
    camera = CameraConfig.preset("small")
    config = ProjectorConfig(dot_count=300, dot_size=0.003)
    scene = scene_from_dict({"objects": {"wall": {"type": "plane", "distance": 1.0, "size": [5.0, 5.0],
                                                  "albedo": 1.0}}})
    renderer = scene_renderer(scene, camera, None, config, RenderConfig(spp=16), Rig(baseline=(0, 0, 0)))
    image = renderer.render()
    v, p = camera.lens.sensor_distance, camera.sensor.pixel_pitch
    found = 0
    for x, y in dot_directions(config):
        u, w = camera.sensor.width / 2 + x * v / p, camera.sensor.height / 2 + y * v / p
        if not (3 <= u < camera.sensor.width - 3 and 3 <= w < camera.sensor.height - 3):
            continue
        i, j = int(w), int(u)
        patch = image[i - 3:i + 4, j - 3:j + 4]
        yy, xx = np.mgrid[i - 3:i + 4, j - 3:j + 4] + 0.5
        assert patch.sum() > 0, (x, y)
        assert (patch * xx).sum() / patch.sum() == pytest.approx(u, abs=0.5)
        assert (patch * yy).sum() / patch.sum() == pytest.approx(w, abs=0.5)
        found += 1
    assert found >= 10
