"""Sharp images along fixed Sobol light paths against Mitsuba's own particle tracer.

Both estimate the same pinhole image of the projected dots; the reference is Mitsuba's
``ptracer`` at many paths per pixel, on a tiny 64 x 48 camera whose projector lights a
little more than its view. What each tolerance allows for is measured and stated beside it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy import ndimage

from optisim.config import CameraConfig, SensorConfig
from optisim.motion import Pose, Rig
from optisim.render.frame import FrameRenderer, RenderConfig, scene_renderer
from optisim.render.layered import grain
from optisim.render.lightpaths import sobol_points
from optisim.render.projector import ProjectorConfig
from optisim.render.scene import scene_from_dict
from optisim.render.variant import use_variant

mi = pytest.importorskip("mitsuba")
TINY = CameraConfig(sensor=SensorConfig(64, 48, 19.44e-6))
NARROW = ProjectorConfig(field_of_view=(8.0, 6.0))  # the tiny camera sees 4.3 x 3.2 degrees
RIG = Rig(baseline=(0.02, 0.0, 0.0))  # a little parallax, so the plate casts a shadow
SOBOL = RenderConfig(integrator="ptracer", light_paths="sobol", spp=16, seed=1)
MITSUBA = dataclasses.replace(SOBOL, light_paths="mitsuba")
# a wall, a plate slanted 40 degrees before it, and a darker card: shadows, slant, albedo
OBJECTS = {"wall": {"type": "plane", "distance": 1.5, "size": [4.0, 4.0], "albedo": 0.8},
           "plate": {"type": "plane", "center": [0.01, 0.0, 0.9], "size": [0.03, 0.05], "albedo": 0.5,
                     "normal": [0.64, 0.0, -0.77]},
           "card": {"type": "box", "center": [-0.015, 0.0, 1.2], "size": [0.01, 0.06, 0.01], "albedo": 0.3}}


@pytest.fixture(scope="module", autouse=True)
def llvm():
    use_variant("llvm")


def sharp(config: RenderConfig, objects=OBJECTS, projector=NARROW) -> FrameRenderer:
    return scene_renderer(scene_from_dict({"objects": objects}), TINY, None, projector, config, RIG)


def blurred_difference(a: np.ndarray, b: np.ndarray) -> float:
    """Relative L2 difference after a 1 px Gaussian: what survives the lens's blur."""
    a, b = ndimage.gaussian_filter(a, 1.0), ndimage.gaussian_filter(b, 1.0)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_the_sobol_paths_estimate_the_particle_tracers_image():
    """The same image as Mitsuba's particle tracer at 4096 paths per pixel: the same light
    in total and pixel by pixel, within the reference's own grain.

    Measured: totals within 0.11 %; blurred difference 0.0030 against 0.0039 between two
    seeds of the reference itself.
    """
    reference = sharp(dataclasses.replace(MITSUBA, spp=4096)).render()
    other_seed = sharp(dataclasses.replace(MITSUBA, spp=4096, seed=2)).render()
    image = sharp(dataclasses.replace(SOBOL, spp=256)).render()
    assert reference.sum() > 0
    assert image.sum() == pytest.approx(reference.sum(), rel=0.005)
    assert blurred_difference(image, reference) < 1.5 * blurred_difference(other_seed, reference)


def test_the_sobol_paths_leave_a_fraction_of_the_particle_tracers_grain():
    """Four seeds at 16 paths per pixel each: the spread of the Sobol images is under a
    third of the particle tracer's (measured 0.0035 against 0.043, a twelfth)."""
    sobol = grain([sharp(dataclasses.replace(SOBOL, seed=s)).render() for s in range(4)])
    ptracer = grain([sharp(dataclasses.replace(MITSUBA, seed=s)).render() for s in range(4)])
    assert sobol < ptracer / 3


def test_the_projectors_half_is_kept_only_while_the_projector_and_its_texture_stand_still():
    """Moving the camera reuses the traced hits; the image is the one a fresh renderer at
    the new pose makes. Moving the projector or changing its texture traces again."""
    renderer = sharp(SOBOL)
    renderer.render()
    turn = Pose.from_axis_angle((0, 1, 0), 0.01, (0.002, 0.0, 0.0)).matrix
    projector_pose = renderer.projector_pose
    renderer.set_poses(turn, projector_pose)
    fresh = FrameRenderer(renderer_shapes(), TINY, None, NARROW, SOBOL, turn, projector_pose)
    moved = renderer.render()
    assert np.abs(moved - fresh.render()).max() <= 1e-6 * moved.max()
    assert not np.allclose(moved, sharp(SOBOL).render())  # the turn moved the dots
    shifted = Pose.from_axis_angle((1, 0, 0), 0.0, (0.01, 0.0, 0.0)).matrix @ projector_pose
    renderer.set_poses(turn, shifted)
    fresh = FrameRenderer(renderer_shapes(), TINY, None, NARROW, SOBOL, turn, shifted)
    assert np.abs(renderer.render() - fresh.render()).max() <= 1e-6 * moved.max()
    w, h = NARROW.texture_size
    half = np.zeros((h, w), np.float32)
    half[:, : w // 2] = 1.0
    renderer.set_texture(half)
    fresh = FrameRenderer(renderer_shapes(), TINY, None, NARROW, SOBOL, turn, shifted, texture=half)
    assert np.abs(renderer.render() - fresh.render()).max() <= 1e-6 * moved.max()


def renderer_shapes() -> dict:
    from optisim.render.scene import scene_shapes

    return scene_shapes(scene_from_dict({"objects": OBJECTS}))


@pytest.mark.parametrize("change", ["inter-reflections", "ambient", "mitsuba"])
def test_mitsubas_particle_tracer_renders_what_the_sobol_paths_do_not_cover(change):
    """One bounce from the projector is all the Sobol paths carry: with inter-reflections
    or an ambient light (or when asked), Mitsuba's particle tracer renders the image."""
    config, projector = SOBOL, NARROW
    if change == "inter-reflections":
        config = dataclasses.replace(SOBOL, max_depth=3)
    elif change == "ambient":
        projector = dataclasses.replace(NARROW, ambient=0.01)
    else:
        config = MITSUBA
    assert sharp(SOBOL).light_paths is not None
    assert sharp(config, projector=projector).light_paths is None


def test_sobol_points_are_balanced_and_seeded():
    """A power of two near the request; every point in [0, 1)^2, each of the 16 x 16 cells
    holding the same count (Sobol's balance); other seeds scramble other points."""
    points = sobol_points(1000, seed=3)
    assert points.shape == (2, 1024)
    assert points.min() >= 0 and points.max() < 1
    cells = np.floor(points * 16).astype(int)
    counts = np.bincount(cells[1] * 16 + cells[0], minlength=256)
    assert counts.min() == counts.max() == 4
    assert np.array_equal(points, sobol_points(1000, seed=3))
    assert not np.allclose(points, sobol_points(1000, seed=4))


def test_many_paths_are_traced_in_launches_of_bounded_size(monkeypatch):
    """Beyond one launch the paths go in chunks, traced again in every frame: the same
    image as one launch of the same paths (what bounds memory for a large --spp)."""
    from optisim.render import lightpaths

    whole = sharp(SOBOL).render()
    monkeypatch.setattr(lightpaths, "CHUNK", 2**12)
    renderer = sharp(SOBOL)
    assert renderer.light_paths.count > 4 * lightpaths.CHUNK
    chunked = renderer.render()
    assert np.allclose(chunked, whole, rtol=1e-5, atol=1e-6 * whole.max())
    assert renderer.light_paths._hits is None  # nothing kept between frames
