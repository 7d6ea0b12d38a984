"""Motion sequences: the adaptive step bound measured independently, timestamps, files."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from conftest import assert_one_line_error
from optisim.config import CameraConfig
from optisim.motion import LinearTranslation, Rig, ServoOscillation
from optisim.render.frame import RenderConfig, scene_renderer
from optisim.render.projector import ProjectorConfig, dot_directions
from optisim.render.scene import scene_from_dict
from optisim.render.sequence import SequenceConfig, SequenceRenderer, adaptive_times, fixed_times, write_sequence
from optisim.render.variant import use_variant

SMALL = CameraConfig.preset("small")
WALL_DEPTH = 0.9


@pytest.fixture(scope="module", autouse=True)
def llvm():
    use_variant("llvm")


def wall():
    return scene_from_dict({"objects": {"wall": {"type": "plane", "distance": WALL_DEPTH, "size": [6.0, 6.0]}}})


def analytic_dot_pixels(camera, rig, trajectory, t, projector):
    """Dots on the plane z = WALL_DEPTH seen by the camera, by ray-plane intersection and
    the thin-lens chief-ray projection, written out here from scratch."""
    proj = rig.projector_pose(trajectory, t)
    cam = rig.camera_pose(trajectory, t)
    d = np.concatenate([dot_directions(projector), np.ones((len(dot_directions(projector)), 1))], 1)
    d_world = d @ proj.rotation.T
    s = (WALL_DEPTH - proj.translation[2]) / d_world[:, 2]
    hits = proj.translation + s[:, None] * d_world
    local = (hits - cam.translation) @ cam.rotation
    f_px = camera.lens.sensor_distance / camera.sensor.pixel_pitch
    u = camera.sensor.width / 2 + f_px * local[:, 0] / local[:, 2]
    v = camera.sensor.height / 2 + f_px * local[:, 1] / local[:, 2]
    inside = (u >= 0) & (u <= camera.sensor.width) & (v >= 0) & (v <= camera.sensor.height)
    return np.stack([u, v], 1), inside


@pytest.mark.parametrize("trajectory", [ServoOscillation(amplitude=2.0), LinearTranslation(velocity=(0.2, 0.05, 0))],
                         ids=["servo", "linear"])
@pytest.mark.parametrize("mount", ["rig", "world"])
def test_no_dot_moves_more_than_a_pixel_between_frames(trajectory, mount):
    rig = Rig(projector_mount=mount)
    projector = ProjectorConfig()
    renderer = scene_renderer(wall(), SMALL, None, projector, RenderConfig(spp=1), rig, trajectory)
    sequence = SequenceRenderer(renderer, trajectory, rig, projector, SequenceConfig(window=0.05))
    times = sequence.times()
    assert times[0] == 0.0 and times[-1] == pytest.approx(0.05, abs=1e-12)
    assert np.all(np.diff(times) > 0)
    steps = []
    for a, b in zip(times[:-1], times[1:]):
        pa, ia = analytic_dot_pixels(SMALL, rig, trajectory, a, projector)
        pb, ib = analytic_dot_pixels(SMALL, rig, trajectory, b, projector)
        both = ia & ib
        steps.append(np.linalg.norm(pa[both] - pb[both], axis=1).max())
    assert max(steps) <= 1.0 + 1e-6
    # adaptive, not wasteful: the steps use most of the allowance somewhere
    total_motion = max(steps) * (len(times) - 1)
    assert max(steps) > 0.5 or total_motion < 1.0


def test_adaptive_times_follow_the_speed():
    # a point moving at 100 px/s, then 400 px/s: steps of 1/100 s then 1/400 s
    position = lambda t: 100 * t if t < 0.02 else 2 + 400 * (t - 0.02)  # noqa: E731
    times = adaptive_times(lambda a, b: abs(position(b) - position(a)), 0.0, 0.04, 1.0)
    steps = np.abs(np.diff([position(t) for t in times]))
    assert steps.max() <= 1.0 + 1e-9
    assert len(times) - 1 <= 1.5 * (2 + 8)  # near the 10 steps an oracle needs
    assert times[-1] == pytest.approx(0.04)


def test_fixed_rate_times():
    times = fixed_times(0.1, 0.05, 1000)
    assert len(times) == 51 and times[0] == 0.1 and times[-1] == pytest.approx(0.15)
    assert np.allclose(np.diff(times), 0.001)


def test_write_sequence_layout_and_depth(tmp_path):
    import OpenEXR

    rig, trajectory, projector = Rig(), ServoOscillation(), ProjectorConfig()
    renderer = scene_renderer(wall(), SMALL, None, projector, RenderConfig(spp=2), rig, trajectory)
    sequence = SequenceRenderer(renderer, trajectory, rig, projector, SequenceConfig(window=0.01))
    meta = write_sequence(sequence, tmp_path / "seq", metadata={"scene": "wall"})
    out = tmp_path / "seq"
    with open(out / "timestamps.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["file"] for r in rows] == [f"frame_{i:05d}.exr" for i in range(meta["frames"])]
    assert float(rows[-1]["t_s"]) == pytest.approx(0.01)
    assert meta["max_step_displacement_px"] <= 1.0
    for row in rows:
        with OpenEXR.File(str(out / row["file"])) as exr:
            assert exr.channels()["Y"].pixels.shape == (180, 320)
    with OpenEXR.File(str(out / "depth_mid.exr")) as exr:
        mid = exr.channels()["Y"].pixels
    # the wall at 0.9 m seen from the rig rotated by the servo at mid-window: the centre
    # pixel's depth is 0.9 m up to the pivot offset's cos/translation, well under 1 mm
    assert mid[90, 160] == pytest.approx(WALL_DEPTH, abs=1e-3)
    assert (out / "preview.gif").stat().st_size > 0
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]


def test_same_seed_same_sequence():
    rig, trajectory, projector = Rig(), LinearTranslation(), ProjectorConfig()

    def frames():
        renderer = scene_renderer(wall(), SMALL, np.ones((8, 8), np.float32), projector, RenderConfig(spp=2), rig,
                                  trajectory)
        return [f.image for f in SequenceRenderer(renderer, trajectory, rig, projector,
                                                  SequenceConfig(window=0.005)).frames()]

    a, b = frames(), frames()
    assert len(a) == len(b) >= 2
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], a[-1])  # and the motion does change the image


@pytest.mark.parametrize("renderer_kind", ["traced", "layered"])
def test_images_are_the_frames_without_their_depth(renderer_kind):
    """The event paths take images() (no depth cast per frame): the same times and images."""
    rig, trajectory, projector = Rig(), LinearTranslation(), ProjectorConfig()

    def sequence():
        renderer = scene_renderer(wall(), SMALL, np.ones((8, 8), np.float32), projector,
                                  RenderConfig(spp=2, renderer=renderer_kind), rig, trajectory)
        return SequenceRenderer(renderer, trajectory, rig, projector, SequenceConfig(window=0.005))

    frames, images = list(sequence().frames()), list(sequence().images())
    assert len(images) == len(frames) >= 2
    assert all(t == f.t and np.array_equal(image, f.image) for (t, image), f in zip(images, frames))

def test_bad_scene_file_is_one_line_and_writes_nothing(cli, tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[objects.box]\ntype = \"box\"\ndistance = 1.0\nsize = [1, -1, 1]\n")
    out = tmp_path / "out"
    result = cli("render-sequence", bad, "--out", out, "--variant", "llvm")
    assert_one_line_error(result, "size")
    assert not out.exists()
    result = cli("render-sequence", tmp_path / "missing.toml", "--out", out)
    assert_one_line_error(result, "missing.toml")
    result = cli("render-sequence", "wall", "--set", "objects.wall.colour=1", "--out", out)
    assert_one_line_error(result, "colour")
    assert not out.exists()
