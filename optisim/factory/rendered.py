"""Rendered samples: whole scenes, end to end, for evaluation (zero-shot tests).

Sample i: the recipe's scene (with its layouts redrawn from the sample's seed, or the
benchmark box moved to the i-th distance), the rig moving over one window from a
random phase, every frame rendered by the recipe's renderer (``render.renderer``: the
layered one by default, each depth layer blurred by the same PSF as the bank's; the
traced reference light-traces every path through the coded aperture), emulated into
events and accumulated into the event frame; the ground truth is the depth at
mid-window.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np

from .observe import camera_for, events_to_frame, seeds, trajectory_for, warm_sequence, window_start
from .recipe import Recipe

if TYPE_CHECKING:
    from ..render.sequence import SequenceRenderer


def sample_scene(recipe: Recipe, index: int, layout_seed: int):
    """The scene of sample ``index`` and its object distance (NaN if none)."""
    from ..render.scene import load_scene

    cfg = recipe.scenes
    overrides = list(cfg.overrides)
    distance = math.nan
    if cfg.distances:
        distance = float(cfg.distances[index % len(cfg.distances)])
        overrides.append(f"{cfg.distance_key}={distance}")
    scene = load_scene(cfg.scene, overrides)
    if cfg.reseed_layouts:
        scene = scene.with_seed(layout_seed)
    return scene, distance


@dataclasses.dataclass
class SampleSetup:
    """What sample ``index`` renders: its frame sequence, seeds and object distance."""

    sequence: SequenceRenderer
    start: float
    emulator_seed: int
    distance: float
    seed: int


def sample_setup(recipe: Recipe, index: int, render_seed: int | None = None, start: float | None = None
                 ) -> SampleSetup:
    """The sequence of sample ``index`` (``render_seed`` replaces its own, to measure grain;
    ``start`` its window's start, to see a scene at a bank phase's window)."""
    from ..apertures import load_aperture
    from ..render.frame import scene_renderer
    from ..render.sequence import SequenceRenderer

    seed = int(np.random.SeedSequence([recipe.seed, 3, index]).generate_state(1)[0])
    own_seed, emulator_seed, phase, _ = seeds(recipe.seed, 3, index)
    scene, distance = sample_scene(recipe, index, seed % (2**31))
    camera = camera_for(recipe)
    start = window_start(recipe, phase, recipe.bank.phase_span) if start is None else start
    trajectory = trajectory_for(recipe)
    render = dataclasses.replace(recipe.render, seed=own_seed if render_seed is None else render_seed)
    aperture = load_aperture(recipe.aperture)
    renderer = scene_renderer(scene, camera, aperture.raster(render.mask_resolution), recipe.projector, render,
                              recipe.rig, trajectory, start, aperture=aperture)
    sequence = SequenceRenderer(renderer, trajectory, recipe.rig, recipe.projector, warm_sequence(recipe, start))
    return SampleSetup(sequence, start, emulator_seed, distance, seed)


def render_sample(recipe: Recipe, index: int, start: float | None = None
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, int]:
    """Sample ``index``: (event frame (C, H, W), depth (H, W), valid (H, W), object distance, seed);
    ``start`` replaces its window's start."""
    setup = sample_setup(recipe, index, start=start)
    sequence, camera = setup.sequence, setup.sequence.camera
    frame = events_to_frame(sequence.images(), recipe, camera.sensor.height,
                            camera.sensor.width, setup.emulator_seed, setup.start)
    depth = sequence.depth_at(setup.start + recipe.sequence.window / 2)  # mid-window, after the warm-up
    valid = (depth > 0) & (depth <= recipe.scenes.max_depth)
    depth = np.where(valid, depth, 0.0).astype(np.float32)
    return frame, depth, valid, setup.distance, setup.seed
