"""The event-frame bank: a wall at many depths, seen by the moving event camera.

For every speed factor, wall depth and motion phase, the wall facing the camera is
rendered with the dot projector over the accumulation window, turned into events
and accumulated into an event frame; one noise-only frame per phase stands for the
blank background. Composed samples are filled from it pixel by pixel.

A bank is cached under the hash of everything it depends on (aperture file, camera,
projector, rig, motion, window, renderer, sensor, representation, bank settings) in
``$OPTISIM_CACHE/banks`` (default ``~/.cache/optisim``): a second build with the same
optics renders nothing.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import os
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
from scipy.signal import fftconvolve

from .. import __version__, optics
from ..config import to_dict
from ..io import atomic_path, stable_hash
from ..render.psf import PSF_MODEL
from .observe import camera_for, events_to_frame, noise_frame, seeds, trajectory_for, warm_sequence, window_start
from .recipe import Recipe

FORMAT = "optisim-bank/4"  # 3: a margin around the view, and the PSF of every depth; 4: walls on sub-pixels
BACKGROUND = -1  # the depth index of an entry that stands for the blank background


@dataclasses.dataclass(frozen=True)
class BankEntry:
    """One bank frame: speed factor, wall depth (or :data:`BACKGROUND`) and phase indices."""

    speed: int
    depth: int
    phase: int


@dataclasses.dataclass(frozen=True)
class Bank:
    """Event frames of the wall: ``frames[speed, depth, phase]`` (C, H, W) each,
    ``background[speed, phase]``, at ``depths`` metres."""

    frames: np.ndarray
    background: np.ndarray
    depths: np.ndarray
    parallax: tuple[float, float]
    """Image shift of the dot pattern per unit of inverse depth, (x, y) pixels x metres:
    the projector's baseline times the focal length in pixels."""
    psfs: np.ndarray
    """(depth_count, P, P) the PSF at each depth (sum 1): what blurs a surface there."""
    margin: int
    """Pixels rendered beyond each border of the view (frames are (C, H + 2m, W + 2m)):
    the light of dots outside the view that blurs into it, and room for parallax shifts."""
    key: str

    @property
    def shape(self) -> tuple[int, int, int]:
        """(C, H, W) of the camera's view."""
        c, h, w = self.frames.shape[-3:]
        return c, h - 2 * self.margin, w - 2 * self.margin

    def crop(self, frame: np.ndarray) -> np.ndarray:
        """The camera's view of a (C, H + 2m, W + 2m) bank frame."""
        m = self.margin
        return frame[:, m:frame.shape[1] - m, m:frame.shape[2] - m]


def cache_dir() -> Path:
    return Path(os.environ.get("OPTISIM_CACHE", Path.home() / ".cache" / "optisim"))


def bank_dependencies(recipe: Recipe) -> dict:
    """Everything the bank's bytes depend on (and nothing else, so other seeds or
    sample counts share a bank)."""
    from ..apertures import load_aperture

    return {
        "aperture_sha256": load_aperture(recipe.aperture).sha256,
        **{k: to_dict(getattr(recipe, k)) for k in ("camera", "projector", "rig", "motion", "sequence", "render",
                                                      "events", "representation", "bins", "bank")},
        "psf_model": PSF_MODEL,
        "format": FORMAT,
        "version": __version__,
    }


def bank_key(recipe: Recipe) -> str:
    return stable_hash(bank_dependencies(recipe))


def bank_entries(recipe: Recipe) -> list[BankEntry]:
    cfg = recipe.bank
    entries = []
    for s in range(len(cfg.speed_factors)):
        for p in range(cfg.phases):
            entries.append(BankEntry(s, BACKGROUND, p))
            entries.extend(BankEntry(s, d, p) for d in range(cfg.depth_count))
    return entries


def parallax(recipe: Recipe) -> tuple[float, float]:
    """Pixels the dot pattern moves per unit of 1/Z: u = u_inf + f_px * b / Z."""
    camera = camera_for(recipe)
    f_px = camera.lens.sensor_distance / camera.sensor.pixel_pitch
    bx, by, _ = recipe.rig.baseline
    return f_px * bx, f_px * by


def margin(recipe: Recipe) -> int:
    """Pixels the bank renders beyond each border: half the largest blur (light from
    dots outside the view) plus the parallax of one bank step (composition shifts by
    up to that much), plus one."""
    camera = camera_for(recipe)
    lens, cfg = camera.lens, recipe.bank
    blur = max(float(optics.blur_diameter_px(z, lens.focal_length, lens.f_number, lens.focus_distance,
                                             camera.sensor.pixel_pitch)) for z in (cfg.depth_min, cfg.depth_max))
    inverse = 1.0 / cfg.depths
    step = float(np.max(np.abs(np.diff(inverse)))) * float(np.hypot(*parallax(recipe)))
    return int(np.ceil(blur / 2) + np.ceil(step) + 1)


def bank_camera(recipe: Recipe):
    """The camera with its sensor grown by the bank's margin on every side (same pixels,
    same optical axis, so the centre crop is the camera's own view)."""
    camera = camera_for(recipe)
    m, sensor = margin(recipe), camera.sensor
    return dataclasses.replace(camera, sensor=dataclasses.replace(sensor, width=sensor.width + 2 * m,
                                                                   height=sensor.height + 2 * m))


def wall_scene(depth: float, albedo: float):
    from ..render.scene import scene_from_dict

    # large enough to fill the view at any bank depth, with room for the motion's swing
    size = [2.0 + 1.2 * depth, 2.0 + 0.8 * depth]
    return scene_from_dict({"name": "bank_wall", "objects": {"wall": {
        "type": "plane", "distance": depth, "size": size, "albedo": albedo}}})


PHASE_KEY = 2**31 - 1  # seeds the phases apart from every (depth + 1) index


def phase_start(recipe: Recipe, speed: int, phase: int) -> float:
    """Window start of a phase: one in each of ``phases`` equal parts of the period
    (stratified), the same for every depth and the background, so that a composed
    sample, which draws one phase for all its depths, is one window of one motion."""
    cfg = recipe.bank
    _, _, jitter, _ = seeds(cfg.seed, speed, PHASE_KEY, phase)
    return window_start(recipe, (phase + jitter) / cfg.phases, cfg.phase_span)


def render_entry(recipe: Recipe, entry: BankEntry) -> np.ndarray:
    """The (C, H, W) event frame of one bank entry (a pure function of recipe and entry)."""
    from ..apertures import load_aperture
    from ..render.frame import scene_renderer
    from ..render.layered import binned, sharp_render, widened
    from ..render.sequence import SequenceRenderer

    cfg = recipe.bank
    camera = bank_camera(recipe)
    render_seed, emulator_seed, _, rng = seeds(cfg.seed, entry.speed, entry.depth + 1, entry.phase)
    start = phase_start(recipe, entry.speed, entry.phase)
    if entry.depth == BACKGROUND:
        return noise_frame(recipe, camera, emulator_seed, start)
    depth = float(cfg.depths[entry.depth])
    trajectory = trajectory_for(recipe, cfg.speed_factors[entry.speed])
    aperture = load_aperture(recipe.aperture)
    render = dataclasses.replace(recipe.render, seed=render_seed)
    sequence_cfg = warm_sequence(recipe, start)
    convolve = cfg.renderer == "convolution"
    # the convolution renderer forms the wall as the layered renderer forms every
    # rendered frame: the sharp image on k x k sub-pixels (the same light paths per
    # pixel), the PSF at their pitch, the mean over each pixel's sub-pixels after the
    # convolution. A sharp image on whole pixels convolved with the pixel-integrated PSF
    # would integrate each dot over a pixel twice: footprints 3 % larger at 2.5 m
    # (benchmarks/wall_paths.py), which a network reads as depth.
    k = render.supersample if convolve else 1
    if convolve:
        render = sharp_render(render, cfg.sharp_spp, k)
        mask = None
    else:
        mask = aperture.raster(render.mask_resolution)
    albedo = wall_albedo(cfg.albedo, rng)
    renderer = scene_renderer(wall_scene(depth, albedo), widened(camera, 0, k), mask, recipe.projector, render,
                              recipe.rig, trajectory, start)
    sequence = SequenceRenderer(renderer, trajectory, recipe.rig, recipe.projector, sequence_cfg)
    frames = sequence.images()
    if convolve:
        psf = wall_psf(recipe.aperture, aperture.sha256, widened(camera_for(recipe), 0, k), depth, recipe.render.mount)
        frames = ((t, binned(coded_image(image, psf, aperture.open_fraction), k)) for t, image in frames)
    return events_to_frame(frames, recipe, camera.sensor.height, camera.sensor.width, emulator_seed, start)


def wall_albedo(albedo: tuple[float, float], rng: np.random.Generator) -> float:
    """A bank wall's reflectance, log-uniform over the range."""
    return float(np.exp(rng.uniform(np.log(albedo[0]), np.log(albedo[1]))))


def coded_image(sharp: np.ndarray, psf: np.ndarray, open_fraction: float) -> np.ndarray:
    """The coded-aperture image of a plane at one depth from its pinhole image: each
    point spread by the PSF, the light scaled by the mask's open fraction."""
    return np.clip(fftconvolve(sharp, psf * open_fraction, mode="same"), 0.0, None).astype(np.float32)


@functools.lru_cache(maxsize=64)
def wall_psf(aperture: str, sha256: str, camera, depth: float, mount) -> np.ndarray:
    """The wave PSF at one depth on the camera's pixels (the model every path uses,
    :func:`optisim.render.psf.analytic_psf`), its patch sized to hold the blur and the
    lobes of the mask's strokes."""
    from ..apertures import load_aperture
    from ..render.psf import PSFSpec, analytic_psf, aperture_raster, patch_size

    ap = load_aperture(aperture)
    spec = PSFSpec(camera, size=patch_size(camera, ap, depth, mount), mount=mount)
    return analytic_psf(aperture_raster(ap, spec, [depth]), spec, depth)


def depth_psfs(recipe: Recipe) -> np.ndarray:
    """(depth_count, P, P) the PSF at every bank depth: what the convolution renderer
    blurs the wall with, and what composition blurs a layer's coverage with."""
    from ..apertures import load_aperture

    aperture = load_aperture(recipe.aperture)
    camera = camera_for(recipe)
    return stack_psfs([np.asarray(wall_psf(recipe.aperture, aperture.sha256, camera, float(z), recipe.render.mount),
                                  np.float64) for z in recipe.bank.depths])


def stack_psfs(psfs: list[np.ndarray]) -> np.ndarray:
    """(D, P, P): each PSF scaled to sum 1 and centred in the largest one's odd size."""
    size = max(p.shape[0] for p in psfs)
    out = np.zeros((len(psfs), size, size))
    for k, p in enumerate(psfs):
        o = (size - p.shape[0]) // 2
        out[k, o:o + p.shape[0], o:o + p.shape[1]] = p / max(float(p.sum()), 1e-12)
    return out


def assemble(recipe: Recipe, results: dict[BankEntry, np.ndarray], psfs: np.ndarray) -> Bank:
    cfg = recipe.bank
    sample = next(iter(results.values()))
    frames = np.zeros((len(cfg.speed_factors), cfg.depth_count, cfg.phases, *sample.shape), np.float32)
    background = np.zeros((len(cfg.speed_factors), cfg.phases, *sample.shape), np.float32)
    for entry, frame in results.items():
        if entry.depth == BACKGROUND:
            background[entry.speed, entry.phase] = frame
        else:
            frames[entry.speed, entry.depth, entry.phase] = frame
    return Bank(frames, background, cfg.depths, parallax(recipe), psfs, margin(recipe), bank_key(recipe))


def bank_path(recipe: Recipe) -> Path:
    return cache_dir() / "banks" / f"{bank_key(recipe)}.h5"


def save_bank(bank: Bank, path: Path, dependencies: dict) -> None:
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["key"] = bank.key
            f.attrs["dependencies"] = json.dumps(dependencies, sort_keys=True)
            f.attrs["parallax"] = np.asarray(bank.parallax)
            f.attrs["margin"] = bank.margin
            f.create_dataset("psfs", data=bank.psfs)
            f.create_dataset("frames", data=bank.frames, compression="gzip", compression_opts=4, shuffle=True)
            f.create_dataset("background", data=bank.background, compression="gzip", compression_opts=4)
            f.create_dataset("depths", data=bank.depths)


@functools.lru_cache(maxsize=2)
def load_bank(path: str | Path) -> Bank | None:
    """A cached bank, or None if there is none (or it is unreadable: it is rebuilt)."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        with h5py.File(path, "r") as f:
            if f.attrs.get("format") != FORMAT:
                return None
            return Bank(f["frames"][...], f["background"][...], f["depths"][...],
                        tuple(float(v) for v in f.attrs["parallax"]), f["psfs"][...], int(f.attrs["margin"]),
                        str(f.attrs["key"]))
    except (OSError, KeyError):
        return None


def build_bank(recipe: Recipe, run_tasks: Callable, progress: Callable[[int], None] | None = None) -> tuple[Path, bool]:
    """Render the recipe's bank unless it is cached; returns its path and whether it was
    rendered now. ``run_tasks(fn, args_list, on_done)`` is an executor's task runner."""
    path = bank_path(recipe)
    if load_bank(path) is not None:
        return path, False
    entries = bank_entries(recipe)
    frames = run_tasks(render_entry, [(recipe, e) for e in entries], progress)
    bank = assemble(recipe, dict(zip(entries, frames)), depth_psfs(recipe))
    save_bank(bank, path, bank_dependencies(recipe))
    load_bank.cache_clear()
    return path, True

