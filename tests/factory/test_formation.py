"""One image formation: what the bank and rendered samples share with a real sensor
(a running sensor at the window's start, light from beyond the view's border, one
motion step), and the settings that make training and evaluation recipes agree."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from optisim.events import EmulatorConfig
from optisim.factory import bank, observe
from optisim.factory.recipe import RECIPES_DIR, load_recipe


def ramp_frames(times: np.ndarray, rates: np.ndarray):
    """Frames whose log intensity rises at per-pixel ``rates`` per second."""
    for t in times:
        yield float(t), np.exp(rates * t).astype(np.float32)


def test_a_warm_sensor_fires_the_expected_events_a_fresh_one_fewer():
    """Log intensity rising by 2-3 ON thresholds over the window (2.5 on average): a
    running sensor, each memorised level wherever its last event left it, fires 2.5
    events per pixel on average; one reset at the window's first frame fires only
    floor(2-3) = 2 everywhere, half an event short."""
    recipe = load_recipe("quick", ["events.preset=clean", "warmup=0.2"])
    threshold = recipe.events.threshold_on
    window = recipe.sequence.window
    rates = np.random.default_rng(0).uniform(2.0, 2.999, size=(40, 50)) * threshold / window
    start = 1.0
    warm = observe.warm_sequence(recipe, start)
    assert warm.start == pytest.approx(start - 0.2) and warm.window == pytest.approx(window + 0.2)
    times = warm.start + np.linspace(0, warm.window, 501)
    frame = observe.events_to_frame(ramp_frames(times, rates), recipe, 40, 50, 0, start)
    assert frame.mean() == pytest.approx(rates.mean() * window / threshold, abs=0.05)
    fresh = observe.events_to_frame(ramp_frames(times[times >= start - 1e-9], rates), recipe, 40, 50, 0, start)
    assert np.all(fresh == 2)


class _Capture:
    """A SequenceRenderer that renders nothing and records its window."""

    seen: list = []

    def __init__(self, renderer, trajectory, rig, projector, config):
        from optisim.config import CameraConfig

        _Capture.seen.append(config)
        self.camera = CameraConfig.preset("small")

    def images(self):
        return iter(())

    def depth_at(self, t):
        return np.ones((2, 2), np.float32)


def test_bank_and_rendered_samples_both_start_before_the_window(monkeypatch):
    import optisim.render.frame as frame_module
    import optisim.render.sequence as sequence_module
    from optisim.factory import rendered

    _Capture.seen = []
    monkeypatch.setattr(frame_module, "scene_renderer", lambda *args, **kwargs: None)
    monkeypatch.setattr(sequence_module, "SequenceRenderer", _Capture)
    counted = []
    fake = lambda frames, recipe, h, w, seed, start: counted.append(start) or np.zeros((1, h, w), np.float32)
    monkeypatch.setattr(bank, "events_to_frame", fake)
    monkeypatch.setattr(rendered, "events_to_frame", fake)
    monkeypatch.setattr(bank, "wall_psf", lambda *args: np.ones((1, 1)))
    composed = load_recipe("quick", ["warmup=0.03"])
    bank.render_entry(composed, bank.BankEntry(0, 1, 0))
    rendered.render_sample(load_recipe("box_obstacle_eval", ["warmup=0.03"]), 0)
    for config, start in zip(_Capture.seen, counted):
        assert config.start == pytest.approx(start - 0.03)  # the sensor runs 30 ms before the window
        assert config.window == pytest.approx(composed.sequence.window + 0.03)
    assert len(counted) == 2


def test_training_and_evaluation_recipes_share_one_image_formation():
    """Same sensor start, motion step, window, camera, focus, aperture and rig in every
    built-in recipe, and every evaluation depth inside the training layouts' range."""
    recipes = [load_recipe(p) for p in sorted(RECIPES_DIR.glob("*.toml"))]
    for field in ("warmup", "sequence", "rig", "events", "projector", "aperture"):
        values = {repr(getattr(r, field)) for r in recipes}
        assert len(values) == 1, (field, values)
    wall = load_recipe("planar_wall")
    clutter = load_recipe("clutter_eval")
    (override,) = [o for o in clutter.scenes.overrides if o.startswith("clutter.depth_range=")]
    near, far = json.loads(override.split("=", 1)[1])
    assert wall.layout.depth_min <= near and far <= wall.layout.depth_max
    box = load_recipe("box_obstacle_eval")
    assert wall.layout.depth_min <= min(box.scenes.distances) and max(box.scenes.distances) <= wall.layout.depth_max


@pytest.mark.slow
def test_the_bank_keeps_the_light_of_dots_beyond_the_border():
    """A far wall (blur 12.8 px) in the convolution bank: the s/2 band along the left and
    right borders fires as many events per pixel as the middle (zero padding without a
    margin lost up to half the light there, and the events with it)."""
    recipe = load_recipe("quick", ["bank.sharp_spp=4", "events.preset=clean"])
    depth = len(recipe.bank.depths) - 1
    m = bank.margin(recipe)
    assert m >= 7  # half the largest blur, plus a bank step's parallax
    frames = [bank.render_entry(recipe, bank.BankEntry(0, depth, p))[0, m:-m, m:-m] for p in range(2)]
    frame = np.mean(frames, axis=0)
    band = np.concatenate([frame[:, :6], frame[:, -6:]], axis=1).mean()
    middle = frame[:, 100:220].mean()
    assert band / middle == pytest.approx(1.0, abs=0.2)


def wall_statistics(frame: np.ndarray) -> dict[str, float]:
    lit = frame > 0
    return {"events_per_lit_pixel": float(frame[lit].mean()), "lit_fraction": float(lit.mean())}


@pytest.mark.slow
@pytest.mark.parametrize("distance", [1.0, 2.5])
def test_a_wall_by_both_paths_fires_alike(distance):
    """The same wall (albedo 0.5, a sideways drift) through the bank's convolution
    renderer and end to end through the rendered path's (layered) renderer: one image
    formation, so the same share of lit pixels within 1.5 % and events per lit pixel
    within 5 %. With the bank's sharp image on whole pixels (each dot integrated over a
    pixel twice) its walls lit 3.4 % more pixels at 2.5 m; with the wave PSF in one path
    only, 25 % fewer at 1.0 m (README Results)."""
    from optisim.factory import rendered

    common = ["camera.sensor.width=96", "camera.sensor.height=64", "motion.kind=linear",
              "motion.velocity=[0.1,0.0,0.0]"]
    composed = load_recipe("quick", common + [
        "bank.albedo=[0.5,0.5]", f"bank.depth_min={distance}", f"bank.depth_max={1.5 * distance}",
        "bank.depth_count=2", f"layout.depth_min={distance}", f"layout.depth_max={1.5 * distance}"])
    m = bank.margin(composed)
    by_bank = bank.render_entry(composed, bank.BankEntry(0, 0, 0))[0, m:-m, m:-m]
    end_to_end = load_recipe("quick", common + [
        "kind=rendered", "scenes.scene=wall", f"scenes.distances=[{distance}]",
        "scenes.distance_key=objects.wall.distance", "scenes.overrides=[\"objects.wall.albedo=0.5\"]"])
    by_render = rendered.render_sample(end_to_end, 0)[0][0]
    a, b = wall_statistics(by_bank), wall_statistics(by_render)
    assert a["lit_fraction"] / b["lit_fraction"] == pytest.approx(1.0, abs=0.015), (a, b)
    assert a["events_per_lit_pixel"] / b["events_per_lit_pixel"] == pytest.approx(1.0, abs=0.05), (a, b)


def test_a_rendered_wall_in_a_bank_phases_window_is_that_phases_frame():
    """The matched comparison (benchmarks/wall_paths.py --matched) renders a sample in the
    window of a bank phase. Under the servo rig's rocking, the wall seen in that window by
    both paths is the same event frame up to noise (pixel correlation 0.92-0.95 measured
    at 320 x 180, over 0.8 here), and not the frame of a window a quarter period later."""
    from optisim.factory import rendered

    common = ["camera.sensor.width=160", "camera.sensor.height=96"]
    composed = load_recipe("planar_wall", common + [
        "bank.albedo=[0.4,0.4]", "bank.depth_min=1.0", "bank.depth_max=1.5", "bank.depth_count=2",
        "bank.phases=4", "layout.depth_min=1.0", "layout.depth_max=1.5"])
    m = bank.margin(composed)
    by_bank = [bank.render_entry(composed, bank.BankEntry(0, 0, p))[:, m:-m, m:-m].sum(0) for p in (0, 1)]
    end_to_end = load_recipe("box_obstacle_eval", common + [
        "scenes.scene=wall", "scenes.distances=[1.0]", "scenes.distance_key=objects.wall.distance",
        "scenes.overrides=[\"objects.wall.albedo=0.4\"]"])
    start = bank.phase_start(composed, 0, 0)
    by_render = rendered.render_sample(end_to_end, 0, start=start)[0].sum(0)

    def correlation(a, b):
        return float(np.corrcoef(a.ravel().astype(np.float64), b.ravel().astype(np.float64))[0, 1])

    same, other = correlation(by_bank[0], by_render), correlation(by_bank[1], by_render)
    assert same > 0.8 and other < same - 0.1, (same, other)


def test_training_flips_across_the_baseline_are_refused(tmp_path):
    """A left-right mirror of a sample is the rig with its projector on the other side:
    its parallax and shadows run the other way (test_compose), so EventDepthDataset
    refuses hflip on a dataset whose projector sits along x, and allows vflip."""
    from optisim.errors import OptisimError
    from optisim.factory.dataset import AugmentConfig, EventDepthDataset
    from optisim.factory.shard import ShardData, write_shard
    from optisim.io import write_json

    n, h, w = 2, 8, 8
    data = ShardData(np.ones((n, 1, h, w), np.float32), np.ones((n, h, w), np.float32), np.ones((n, h, w), np.uint8),
                     np.arange(n), np.zeros(n, np.int64), np.full(n, np.nan, np.float32))
    write_shard(tmp_path / "shard-00000.h5", data, {"kind": "composed"})
    write_json(tmp_path / "manifest.json", {"format": "optisim-dataset/1", "kind": "composed",
                                            "recipe": {"rig": {"baseline": [0.05, 0.0, 0.0]}},
                                            "shards": [{"file": "shard-00000.h5", "samples": n}]})
    off = dict(gain=(1.0, 1.0), poisson=False, background_rate=0.0)
    with pytest.raises(OptisimError, match="hflip"):
        EventDepthDataset(tmp_path, augment=AugmentConfig(hflip=True, **off))
    assert len(EventDepthDataset(tmp_path, augment=AugmentConfig(vflip=True, **off))) == n


@pytest.mark.slow
def test_a_rendered_occluder_leaves_the_shadow_composition_carves():
    """The rendered path's projector shadow (light-traced, sharp camera): a 6 cm plate at
    0.7 m before a wall at 2.5 m darkens a band left of the plate 42.5 (1/0.7 - 1/2.5)
    = 43.7 px wide, where composition carves it (test_compose)."""
    from optisim.factory.observe import camera_for
    from optisim.render.frame import scene_renderer
    from optisim.render.scene import scene_from_dict

    recipe = load_recipe("box_obstacle_eval")
    camera = camera_for(recipe)
    scene = scene_from_dict({"name": "shadow", "objects": {
        "wall": {"type": "plane", "distance": 2.5, "size": [4.0, 3.0], "albedo": 0.5},
        "plate": {"type": "plane", "center": [0.0, 0.0, 0.7], "size": [0.06, 0.03], "albedo": 0.5}}})
    render = dataclasses.replace(recipe.render, spp=8, seed=1)
    image = scene_renderer(scene, camera, None, recipe.projector, render, recipe.rig).render()
    f_px_b = bank.parallax(recipe)[0]
    width = f_px_b * (1 / 0.7 - 1 / 2.5)
    plate_left = camera.sensor.width / 2 - 0.03 / 0.7 * f_px_b / 0.05  # f_px = f_px_b / baseline
    density = np.convolve(image[78:102].sum(axis=0), np.ones(12) / 12, mode="same")  # dots across the plate's rows
    dark = np.flatnonzero(density < 0.15 * np.median(density[density > 0]))
    band = dark[(dark > plate_left - width - 15) & (dark < plate_left)]
    assert band.size == pytest.approx(width, abs=4)
    assert band.max() == pytest.approx(plate_left, abs=7)  # within the dot spacing the density is smoothed over
