"""The coded-aperture sensor: radiometry, the physical mask mount on and off axis.

The off-axis check of the physical mount: for a sensor point S, a lens point A lets
light through when the segment from A to S clears the mask's opening at its front face
(offset d behind the lens) and at its back face (d + t), and A lies inside the lens's
clear aperture. For an open disc of radius R each condition is a disc in the lens
plane (radius R v / (v - z) around -S z / (v - z), z the face's offset), so the light a
pixel receives is the area of three discs' intersection, computed here with shapely,
independently of the renderer.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point

from optisim import optics
from optisim.config import CameraConfig, SensorConfig
from optisim.render.psf import PSFSpec, render_psfs
from optisim.render.sensor import MaskMount, sensor_dict
from optisim.render.variant import use_variant

mi = pytest.importorskip("mitsuba")
N_MASK = 512


@pytest.fixture(scope="module", autouse=True)
def llvm():
    use_variant("llvm")


def disc(n=N_MASK):
    y, x = (np.mgrid[0:n, 0:n] + 0.5) / n - 0.5
    return (x * x + y * y <= 0.25).astype(np.float32)


def emitter_wall(camera, mask, mount=MaskMount(), spp=256, integrator="path", half_size=5.0):
    """A uniformly emitting wall (radiance 1) filling the view at 2 m."""
    return mi.load_dict({
        "type": "scene",
        "integrator": {"type": integrator, "max_depth": 2},
        "sensor": sensor_dict(camera, mask, mount=mount, spp=spp),
        "wall": {"type": "rectangle",
                 "to_world": mi.ScalarTransform4f().translate([0, 0, 2.0]).rotate([1, 0, 0], 180).scale(half_size),
                 "emitter": {"type": "area", "radiance": {"type": "uniform", "value": 1.0}}},
    })


def test_a_pixel_measures_radiance_times_the_open_fraction():
    camera = CameraConfig(sensor=SensorConfig(16, 9, 4 * 19.44e-6))
    full = disc()
    y, x = (np.mgrid[0:N_MASK, 0:N_MASK] + 0.5) / N_MASK - 0.5
    quarter = full * (x < 0) * (y < 0)
    for mask, fraction in ((full, 1.0), (quarter, 0.25)):
        image = np.array(mi.render(emitter_wall(camera, mask, spp=64)))[..., 0]
        assert image.mean() == pytest.approx(fraction, rel=0.01)


def test_pinhole_camera_measures_radiance():
    camera = CameraConfig(sensor=SensorConfig(16, 9, 4 * 19.44e-6))
    image = np.array(mi.render(emitter_wall(camera, None, spp=4)))[..., 0]
    assert np.allclose(image, 1.0, rtol=1e-4)


def test_light_tracing_and_camera_rays_measure_the_same_light():
    camera = CameraConfig(sensor=SensorConfig(40, 24, 4 * 19.44e-6))
    mask = disc()
    path = np.array(mi.render(emitter_wall(camera, mask, spp=16)))[..., 0].mean()
    # a wall just larger than the view, so light paths are not wasted outside it
    light = np.array(mi.render(emitter_wall(camera, mask, spp=1024, integrator="ptracer", half_size=0.3)))[..., 0]
    light = light.mean()
    assert light == pytest.approx(path, rel=0.03)


@pytest.mark.parametrize("depth", [1.0, 2.5])
def test_physical_mount_on_axis_is_the_magnified_pupil(depth):
    """On axis the rays converge on the image point at v': the mask d behind the lens
    acts as a pupil magnified by v' / (v' - d)."""
    offset = 0.002
    spec = PSFSpec(CameraConfig(), size=129, diffraction=False)
    mount = MaskMount(mode="physical", offset=offset, thickness=0.0003, lens_aperture=0.016 / 1.4)
    psf = render_psfs(disc(), spec, [depth], spp=64, mount=mount)[0]
    v_image = 0.016 * depth / (depth - 0.016)
    magnification = v_image / (v_image - offset)
    expected = optics.blur_diameter_px(depth, 0.016, 0.016 / (0.009 * magnification), 0.5, 4.86e-6)
    h, w = psf.shape
    y, x = np.mgrid[0:h, 0:w] + 0.5
    cx, cy = (psf * x).sum(), (psf * y).sum()
    assert (cx, cy) == pytest.approx((h / 2, w / 2), abs=0.05)
    r2 = (psf * ((x - cx) ** 2 + (y - cy) ** 2)).sum()
    assert np.sqrt(8 * (r2 - 2 / 12)) == pytest.approx(expected, rel=0.03)


def transmitted_area(sensor_point, radius, v, offset, thickness, lens_radius):
    """Area of lens points whose ray to the sensor point clears both mask faces and the lens."""
    s = np.asarray(sensor_point)
    region = Point(0, 0).buffer(lens_radius, 256)
    for z in (offset, offset + thickness):
        k = v / (v - z)
        centre = s * (1 - k)
        region = region.intersection(Point(*centre).buffer(radius * k, 256))
    return region.area


def test_physical_mount_vignetting_matches_the_geometry():
    # exaggerated: a 16 x 9 mm sensor behind a thick mask well behind the lens
    offset, thickness, lens_aperture = 0.004, 0.001, 0.014
    camera = CameraConfig(sensor=SensorConfig(32, 18, 0.5e-3))
    mount = MaskMount(mode="physical", offset=offset, thickness=thickness, lens_aperture=lens_aperture)
    physical = np.array(mi.render(emitter_wall(camera, disc(), mount, spp=1024)))[..., 0]
    v = camera.lens.sensor_distance
    pitch = camera.sensor.pixel_pitch
    radius = camera.lens.mask_diameter / 2
    expected = np.zeros_like(physical)
    for i in range(camera.sensor.height):
        for j in range(camera.sensor.width):
            upright = np.array([(j + 0.5 - 16) * pitch, (i + 0.5 - 9) * pitch])
            area = transmitted_area(-upright, radius, v, offset, thickness, lens_aperture / 2)
            expected[i, j] = area / (math.pi * radius**2)
    # a real fall-off: the corners lose light against the centre
    assert expected[0, 0] < 0.9 * expected[9, 16]
    assert np.abs(physical - expected).max() < 0.03 * expected.max()
    assert np.corrcoef(physical.ravel(), expected.ravel())[0, 1] > 0.98
