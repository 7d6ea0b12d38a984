"""Designing a printable mask: the mask and the depth network optimised together.

The mask is a grid of cells (:mod:`.grid`: which may open, the start, the penalties, the
projection and the SVG). Each cell has a logit; its transmission is
``sigmoid(beta * logit)`` with ``beta`` annealed from 1 to ``beta_max``, and over the last
``hard_fraction`` of the steps the forward pass uses the binary mask (straight-through
gradients), so the network learns the mask that will be printed.

Every step images random layouts (the factory's :func:`draw_layers`) as the factory images
its training samples (:mod:`.layouts`: parallax, blurred coverage, projector shadows) from
the expected event frames of walls at the design depths (:mod:`.differentiable`), runs the
network and back-propagates the L1 loss plus printability penalties to both:

* corner contacts: two cells meeting only at a corner (a zero-width joint or a detached
  piece): the product of the four transmissions in the diagonal pattern, per 2 x 2 block;
* single-cell islands: an opaque cell whose four neighbours are open;
* throughput: the open share of the disc below ``min_open_fraction``;
* front and back: a depth range crossing focus needs a mask that differs from its
  180-degree rotation (:mod:`.symmetry`).

The final binary grid is projected onto what :func:`optisim.apertures.check_printability`
accepts (corner contacts closed, opaque islands opened, the minimum throughput restored)
and written as an SVG of cells that :func:`optisim.apertures.load_aperture` reads back
exactly.

The random start decides much of the mask (at a mask learning rate of 0.05 two seeds ended
38 of 89 cells apart), so :func:`optimise_starts` runs several starts and keeps the one
whose printed mask and network read held-out layouts best: the same windows and layouts
for every start, drawn apart from the training ones, so the choice is paired and never
looks at a benchmark scene. On four starts the score did not order them as the benchmark
does (README, "Four starts").
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from scipy import ndimage

from ..config import CameraConfig
from .grid import (allowed_cells, asymmetry, diff_penalties, disc_cells, grid_svg, initial_grid, project_printable,
                   to_logits)

#: Seeds the held-out windows and layouts: one draw for every start and every seed.
HELD_OUT_SEED = 99991

@dataclasses.dataclass(frozen=True)
class DesignSettings:
    """What the optimisation of one mask runs with."""

    focus: float = 0.5
    """Focus distance Z_f, metres."""
    depth_min: float = 0.5
    """Nearest depth of the design range, metres."""
    depth_max: float = 2.5
    """Farthest depth of the design range, metres."""
    grid: int = 13
    """Cells per side of the mask grid (``free`` sets one nozzle per cell). Grids of 9 and 11
    designed masks as good as 13's; the free-form grid's (21) read worse (README, "The cell
    size and the throughput floor")."""
    init: str = "random"
    """Starting mask: ``random`` (each allowed cell open with probability 1/2), or ``w`` or
    ``levin`` (rastered onto the grid). From random starts the optimiser found masks whose
    mean L1 on the medium benchmark's box is 21 % below the W's to 6 % above it; from the W,
    the W with its middle thinned, which ties with it (README)."""
    seed: int = 0
    """Seeds the initial logits, the layouts and the network."""
    sensor: str = "small"
    """The pixels the walls are imaged on, as the benchmark's ``learned_sensor``: ``small``
    (the field of view at 4x the full pitch) or ``crop`` (the full sensor's own pitch, where
    the W and Levin's mask read 7-9 cm lower than a 13 x 13 design of ``small``; a design
    there at the CPU defaults reads 8-10 cm behind them, its network under-trained: a task
    for the GPU settings, README)."""
    camera: CameraConfig = dataclasses.field(default_factory=lambda: CameraConfig.preset("full"))
    """The camera designed for (``--camera``, e.g. from ``optisim calibrate psf``): its lens's
    focal length and mask scale, and for ``crop`` its pixel pitch, as the benchmark takes
    them; the focus is ``focus``."""
    depth_count: int = 6
    """Wall depths of the event frames the layouts are composed from (even in 1/Z)."""
    phases: int = 2
    """Motion windows per wall depth (different dot positions in time)."""
    sharp_spp: int = 8
    """Paths per pixel of the sharp (pinhole) wall frames."""
    steps: int = 800
    """Optimiser steps (mask and network together): from random, the mask settles by step
    800 of 1600."""
    warmup_steps: int = 80
    """Steps that train the network alone on the initial mask first."""
    batch: int = 4
    """Layouts per step."""
    crop: tuple[int, int] = (96, 160)
    """Training window (height, width), pixels."""
    lr_network: float = 3e-3
    """Adam learning rate of the network."""
    lr_mask: float = 0.15
    """Adam learning rate of the mask logits. On four random starts, 0.15 read 10 % lower on
    the medium benchmark's box than 0.05 (the designs before it), 4 % on clutter, 3 % higher
    on edges (README, "The optimiser against its start")."""
    start_logit: float = 1.0
    """Magnitude of the starting logits of open and opaque cells. Small enough for the
    optimiser to flip a cell: from logits of 3.9 (transmission 0.02 / 0.98), 1600 steps
    from the W changed one cell."""
    beta_max: float = 12.0
    """Final sharpness of the sigmoid binarisation."""
    hard_fraction: float = 0.25
    """Share of the last steps with the binary mask in the forward pass."""
    nozzle_mm: float = 0.4
    """Nozzle width: the rim kept opaque, and the cell size of the free-form grid."""
    min_open_fraction: float = 0.15
    """Least open share of the 9 mm disc (light throughput); many designs end on it, and at
    0.25 two starts read as they did at 0.15 (README)."""
    penalty: float = 0.05
    """Weight of the printability penalties, metres of L1 per unit."""
    network: tuple[int, ...] = (8, 16, 32, 64)
    """Widths of the depth network's levels (the quick recipe's)."""
    snapshots: int = 8
    """Masks kept for the evolution strip."""
    starts: int = 1
    """Random starts (seeds ``seed``, ``seed + 1``, ...) optimised one after another; the one
    with the lowest held-out L1 is kept."""
    polish_steps: int = 100
    """Network-only steps on the printed grid before it is scored, the network's learning
    rate falling linearly to zero: the projection onto a printable mask can change cells
    the network has not seen, and at the full rate the last steps' noise decided the score."""
    bound_weight: float = 0.0
    """Weight of the depth bound in the loss (:func:`~.differentiable.depth_bound`): the
    mean over the wall depths' neighbouring pairs of dZ / sqrt(J), J Levin et al.'s KL
    discriminability of the two PSFs, the Cramer-Rao bound on a depth read from one PSF
    patch under the 1/f prior, metres like the L1. It rewards masks that tell depths apart
    where the network does not read them yet (the far end). 0: the L1 alone; at the CPU
    settings weights of 3 and 10 read better than 0 from one start, and no better than the
    best design measured (README, "The depth bound in the design")."""
    bound_noise: float = 0.01
    """Sensor noise relative to the image, for the depth bound (the benchmark's)."""
    held_out_windows: int = 32
    """Windows of ``batch`` held-out layouts each that a finished mask is scored on (a
    step's L1 scatters over 8-55 cm from window to window; the same windows for every start
    keep the comparison paired)."""

    @classmethod
    def gpu(cls, **kw) -> DesignSettings:
        """Settings for a GPU: a denser bank, more windows, longer and larger. On the crop
        the PSF is 4x wider in pixels, so the window is smaller: with its margin of half a
        PSF it must fit the 180 x 320 frames."""
        window = (112, 256) if kw.get("sensor", cls.sensor) == "crop" else (144, 288)
        return cls(**{"depth_count": 16, "phases": 8, "sharp_spp": 32, "steps": 6000, "warmup_steps": 1000,
                      "batch": 16, "crop": window, "network": (16, 32, 64, 128), **kw})


@dataclasses.dataclass
class DesignResult:
    """What an optimisation produced."""

    grid: np.ndarray
    """The printable binary grid (row 0 at the top)."""
    seed: int
    """The seed of this start."""
    held_out_l1_m: float
    """Mean L1 of the network on the held-out layouts seen through the printed grid, metres."""
    losses: list[dict]
    """Per step: ``stage``, ``step``, ``l1_m``, ``penalty``, ``beta``, ``open_fraction``, ``hard``
    (the forward pass binary) and ``flips`` (cells of the binary mask the step changed)."""
    snapshots: list[tuple[int, np.ndarray]]
    """(step, transmission grid) for the evolution strip."""
    seconds: float
    """Wall time of the optimisation."""
    device: str = "cpu"
    """Where the torch graph ran."""
    start: np.ndarray | None = None
    """The starting transmission grid: ``settings.init`` on the grid, before the logits' noise."""


def wall_recipe(settings: DesignSettings, aperture: str = "open"):
    """The factory's planar-wall recipe at the design's focus and bank depths, for its
    camera, with the few large shapes the design's figures were measured with."""
    from ..factory.recipe import load_recipe
    from .run import FEW_LARGE_SHAPES, camera_overrides

    camera = camera_overrides(settings.camera, settings.sensor)
    return load_recipe("planar_wall", [*FEW_LARGE_SHAPES, *camera, f'aperture="{aperture}"',
                                       f"camera.lens.focus_distance={settings.focus}",
                                       f"bank.depth_min={settings.depth_min}", f"bank.depth_max={settings.depth_max}",
                                       f"bank.depth_count={settings.depth_count}", f"bank.phases={settings.phases}",
                                       f"bank.sharp_spp={settings.sharp_spp}",
                                       f"layout.depth_min={settings.depth_min}",
                                       f"layout.depth_max={settings.depth_max}"])


def sharp_walls(recipe, on_frame: Callable[[], None] | None = None, with_times: bool = False):
    """The sharp (pinhole) frames of the bank's walls, as the bank renders them before
    convolving (on ``render.supersample`` x ``render.supersample`` sub-pixels, the same
    light paths per pixel): per phase a (K, T, kH, kW) array (T, the frames of its window,
    varies with the motion's speed there), and the depths (K,).

    They do not depend on the mask, which is what lets the optimiser re-blur them at
    every step. ``with_times`` also returns the frame times of each phase.
    """
    from ..factory.bank import phase_start, wall_albedo, wall_scene
    from ..factory.observe import camera_for, seeds, trajectory_for
    from ..render.frame import scene_renderer
    from ..render.layered import sharp_render, widened
    from ..render.sequence import SequenceRenderer

    cfg = recipe.bank
    k = recipe.render.supersample
    camera = widened(camera_for(recipe), 0, k)
    trajectory = trajectory_for(recipe)
    out, all_times = [], []
    for phase in range(cfg.phases):
        start = phase_start(recipe, 0, phase)
        sequence_cfg = dataclasses.replace(recipe.sequence, start=start)
        per_depth, times = [], None
        for level, depth in enumerate(cfg.depths):
            render_seed, _, _, rng = seeds(cfg.seed, 0, level + 1, phase)
            render = sharp_render(dataclasses.replace(recipe.render, seed=render_seed), cfg.sharp_spp, k)
            renderer = scene_renderer(wall_scene(float(depth), wall_albedo(cfg.albedo, rng)), camera, None,
                                      recipe.projector, render, recipe.rig, trajectory, start)
            sequence = SequenceRenderer(renderer, trajectory, recipe.rig, recipe.projector, sequence_cfg)
            times = sequence.times() if times is None else times  # one time grid for every depth
            per_depth.append(np.stack([image for _, image in sequence.images(times)]))
            if on_frame is not None:
                on_frame()
        out.append(np.stack(per_depth))
        all_times.append(times)
    frames, depths = [p.astype(np.float32) for p in out], np.asarray(cfg.depths, dtype=np.float64)
    return (frames, depths, all_times) if with_times else (frames, depths)


def surrogate_agreement(recipe, aperture_name: str, sharp: list[np.ndarray], depths: np.ndarray, times: list,
                        emulator_seed: int = 0) -> dict:
    """The expected counts of :func:`~.differentiable.expected_counts` beside the event
    emulator's counts on the same coded frames of every wall (phase 0): the Pearson
    correlation over pixels (also after a 5 x 5 box sum, the scale of a blurred dot) and
    the ratio of the totals, in all and per wall."""
    from ..apertures import load_aperture
    from ..factory.bank import coded_image, wall_psf
    from ..factory.observe import camera_for, events_to_frame
    from ..render.layered import binned, widened
    from . import differentiable as diff

    aperture = load_aperture(aperture_name)
    k = recipe.render.supersample
    fine = widened(camera_for(recipe), 0, k)
    emulated, expected = [], []
    for level, depth in enumerate(depths):
        psf = wall_psf(aperture_name, aperture.sha256, fine, float(depth), recipe.render.mount)
        coded = np.stack([binned(coded_image(f, psf, aperture.open_fraction), k) for f in sharp[0][level]])
        h, w = coded.shape[-2:]
        frame = events_to_frame(zip(times[0].tolist(), coded), recipe, h, w, emulator_seed, float(times[0][0]))
        emulated.append(frame.sum(0))
        expected.append(diff.expected_counts(torch.from_numpy(coded).double(), recipe.events).numpy())
    a, b = np.stack(emulated).astype(np.float64), np.stack(expected)
    box = lambda x: ndimage.uniform_filter(x, size=(1, 5, 5)) * 25  # noqa: E731
    return {"pearson_pixel": float(np.corrcoef(a.ravel(), b.ravel())[0, 1]),
            "pearson_5x5": float(np.corrcoef(box(a).ravel(), box(b).ravel())[0, 1]),
            "total_ratio": float(b.sum() / max(a.sum(), 1e-9)),
            "depth_ratios": (b.sum(axis=(1, 2)) / np.maximum(a.sum(axis=(1, 2)), 1e-9)).tolist(),
            "emulated_events": float(a.sum()), "depths_m": depths.tolist()}


def optimise_mask(settings: DesignSettings, sharp: list[np.ndarray], depths: np.ndarray, recipe,
                  on_step: Callable[[dict], None] | None = None, device: torch.device | str = "cpu") -> DesignResult:
    """Optimise the mask grid and a depth network together on layouts composed from ``sharp``,
    the torch graph (walls, PSFs, network) on ``device``."""
    from ..factory.bank import parallax as bank_parallax
    from ..factory.compose import draw_layers
    from ..factory.observe import camera_for
    from ..render.layered import widened
    from ..train.config import ModelConfig
    from ..train.model import DepthNet
    from . import differentiable as diff
    from .layouts import Window, image_layouts, layout_stack, parallax_room, to_device
    from .symmetry import crosses_focus

    t0 = time.perf_counter()
    device = torch.device(device)
    torch.manual_seed(settings.seed)
    rng = np.random.default_rng(settings.seed)
    grid = settings.grid
    sub = max(1, 104 // grid)  # raster pixels per cell: the PSF sees each cell as a block
    n = grid * sub
    allowed_np = allowed_cells(grid, settings.nozzle_mm)
    allowed = torch.from_numpy(allowed_np.astype(np.float64)).to(device)
    disc = disc_cells(grid)
    start = initial_grid(settings.init, grid, settings.nozzle_mm, settings.seed)
    logits = torch.tensor(to_logits(start, settings.start_logit, rng), device=device, requires_grad=True)
    camera = camera_for(recipe)
    k = recipe.render.supersample  # the sharp walls' sub-pixels per pixel side, as the bank's
    size, margin = psf_window(camera, depths, k)
    model = diff.PSFModel.build(widened(camera, 0, k), depths, size, n, dtype=torch.float32).to(device)
    emulator = recipe.events
    frames = [torch.from_numpy(p).to(device) for p in sharp]  # per phase (K, T, kH, kW)
    height, width = sharp[0].shape[-2] // k, sharp[0].shape[-1] // k
    check_window(settings.crop, margin, height, width)
    net = DepthNet(ModelConfig(widths=settings.network, min_depth=0.3, max_depth=3.0)).to(device)
    opt_net = torch.optim.Adam(net.parameters(), lr=settings.lr_network)
    opt_mask = torch.optim.Adam([logits], lr=settings.lr_mask)
    symmetric_matters = crosses_focus(settings.depth_min, settings.depth_max, settings.focus)
    total = settings.warmup_steps + settings.steps
    keep = set(np.linspace(settings.warmup_steps, total - 1, settings.snapshots).round().astype(int).tolist())
    losses, snapshots = [], []
    ch, cw = settings.crop
    previous = None  # the binary mask of the last step, for the flips each step makes

    parallax = bank_parallax(recipe)
    room = parallax_room(parallax, depths, ((height - ch - 2 * margin) // 2, (width - cw - 2 * margin) // 2))

    def draw(rng: np.random.Generator, mask: torch.Tensor, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        """``count`` layouts in one random window, imaged as the factory images them from the
        walls seen through ``mask``."""
        # one window for the whole batch: the walls are re-blurred only there, with room for
        # the parallax gathers and a margin of half a PSF (the light from outside)
        phase = int(rng.integers(len(frames)))
        y = int(rng.integers(margin + room[0], height - ch - margin - room[0] + 1))
        x = int(rng.integers(margin + room[1], width - cw - margin - room[1] + 1))
        window = Window(y, x, ch, cw, *room, margin)
        wy, wx = window.walls
        region = frames[phase][..., k * (wy.start - margin):k * (wy.stop + margin),
                               k * (wx.start - margin):k * (wx.stop + margin)]
        psfs = diff.psf(mask, model)
        walls = diff.wall_event_frames(mask, model, region, emulator, k, psfs).float()[:, margin:-margin,
                                                                                     margin:-margin]
        stack = None
        while stack is None or not bool((stack.depth > 0).any()):  # nothing in the window teaches nothing
            layouts = [draw_layers(rng, height, width, recipe.layout) for _ in range(count)]
            stack = layout_stack(layouts, (height, width), window, depths, parallax, rng)
        stack = to_device(stack, device)
        return image_layouts(walls, psfs, stack, window, count, k), stack.depth[:, None], psfs

    gaps = torch.from_numpy(np.diff(depths)).to(device)

    for step in range(total):
        designing = step >= settings.warmup_steps
        progress = (step - settings.warmup_steps) / max(settings.steps - 1, 1) if designing else 0.0
        beta = 1.0 + (settings.beta_max - 1.0) * progress
        soft = torch.sigmoid(beta * logits) * allowed
        hard = (soft > 0.5).to(soft.dtype)
        t = hard + soft - soft.detach() if progress >= 1 - settings.hard_fraction else soft
        batch, target, psfs = draw(rng, t.repeat_interleave(sub, 0).repeat_interleave(sub, 1), settings.batch)
        pred = net(batch)
        l1 = diff.masked_l1(pred, target)
        open_share = (t * allowed).sum() / disc
        penalty = (diff_penalties(t, allowed) + 10 * torch.relu(settings.min_open_fraction - open_share)
                   + (torch.relu(0.1 - asymmetry(t)) if symmetric_matters else 0.0))
        bound = diff.depth_bound(psfs, gaps, settings.bound_noise)
        loss = l1 + settings.penalty * penalty + settings.bound_weight * bound
        opt_net.zero_grad()
        opt_mask.zero_grad()
        loss.backward()
        opt_net.step()
        if designing:
            opt_mask.step()
        # cells whose binary value this step's mask update changed: once the forward pass is
        # binary, each flip changes the PSF the network reads
        now = (torch.sigmoid(logits.detach()) > 0.5) & (allowed > 0)
        flips = 0 if previous is None else int((now != previous).sum())
        previous = now
        row = {"stage": "design" if designing else "warmup", "step": step, "l1_m": float(l1.detach()),
               "penalty": float(penalty.detach()), "bound_m": float(bound.detach()), "beta": beta,
               "open_fraction": float(open_share.detach()), "hard": bool(progress >= 1 - settings.hard_fraction),
               "flips": flips}
        losses.append(row)
        if step in keep:
            snapshots.append((step, soft.detach().cpu().numpy().copy()))
        if on_step is not None:
            on_step(row)
    final = torch.sigmoid(settings.beta_max * logits).detach().cpu().numpy() * allowed_np
    grid_out = project_printable(final, allowed_np, logits.detach().cpu().numpy(), settings.min_open_fraction, disc)
    if symmetric_matters and np.array_equal(grid_out, grid_out[::-1, ::-1]):
        raise RuntimeError("the designed mask is centrosymmetric although the depth range crosses focus")
    printed = torch.from_numpy(grid_out.astype(np.float64)).to(device)
    printed = printed.repeat_interleave(sub, 0).repeat_interleave(sub, 1)
    # the network's rate falls to zero over the polish: at the full rate its last steps
    # decided the score (one mask read 22 or 59 cm from networks a last bit apart; 15.2
    # and 15.5 with the decay)
    for i in range(settings.polish_steps):
        for group in opt_net.param_groups:
            group["lr"] = settings.lr_network * (1 - i / settings.polish_steps)
        batch, target, _ = draw(rng, printed, settings.batch)
        l1 = diff.masked_l1(net(batch), target)
        opt_net.zero_grad()
        l1.backward()
        opt_net.step()
        if on_step is not None:
            on_step({"stage": "polish", "step": i, "l1_m": float(l1.detach()), "lr_network": group["lr"]})
    held_rng = np.random.default_rng(HELD_OUT_SEED)
    held_out = []
    # scored as trained, each window normalised by its own statistics: with the running
    # means of windows that differ this much the network read 15-68 cm
    with torch.no_grad():
        for i in range(settings.held_out_windows):
            batch, target, _ = draw(held_rng, printed, settings.batch)
            held_out.append(float(diff.masked_l1(net(batch), target)))
            if on_step is not None:
                on_step({"stage": "score", "step": i, "l1_m": held_out[-1]})
    return DesignResult(grid_out, settings.seed, float(np.mean(held_out)), losses, snapshots,
                        time.perf_counter() - t0, str(device), start)


def work_units(settings: DesignSettings) -> int:
    """Calls to ``on_step`` of :func:`optimise_starts`: per start the warm-up and the joint
    steps, then the network's polish on the printed grid and the held-out windows (a tenth
    of a default run, most of a ``--steps 0`` run)."""
    return settings.starts * (settings.warmup_steps + settings.steps + settings.polish_steps
                              + settings.held_out_windows)


def optimise_starts(settings: DesignSettings, sharp: list[np.ndarray], depths: np.ndarray, recipe,
                    on_step: Callable[[dict], None] | None = None,
                    device: torch.device | str = "cpu") -> tuple[DesignResult, list[DesignResult]]:
    """``settings.starts`` optimisations, from seeds ``seed``, ``seed + 1``, ...: the one with
    the lowest held-out L1, and all of them in the order run."""
    results = [optimise_mask(dataclasses.replace(settings, seed=settings.seed + i), sharp, depths, recipe, on_step,
                             device)
               for i in range(settings.starts)]
    return min(results, key=lambda r: r.held_out_l1_m), results


def check_window(crop: tuple[int, int], margin: int, height: int, width: int) -> None:
    """Fail unless a training window of ``crop`` pixels with ``margin`` on every side fits
    frames of ``height`` x ``width``."""
    from ..errors import OptisimError

    if crop[0] + 2 * margin > height or crop[1] + 2 * margin > width:
        raise OptisimError(f"the design's window of {crop[0]} x {crop[1]} px with a margin of {margin} px (half "
                           f"the largest PSF) does not fit the {height} x {width} frames; narrow --depths")


def check_recipe_window(settings: DesignSettings, recipe) -> None:
    """:func:`check_window` for the walls ``recipe`` renders, before any is rendered."""
    from ..factory.observe import camera_for

    camera = camera_for(recipe)
    _, margin = psf_window(camera, recipe.bank.depths, recipe.render.supersample)
    check_window(settings.crop, margin, camera.sensor.height, camera.sensor.width)


def psf_window(camera, depths, supersample: int) -> tuple[int, int]:
    """The PSF patch side on sub-pixels (the largest blur of Eq. 1 and 4 px of diffraction
    lobes on each side) and the margin in pixels a training window needs around it so
    its edges see the light from outside (half the patch, and one more)."""
    k = supersample
    blur = max(optics_blur(camera, float(z)) for z in depths)
    size = 2 * int(math.ceil(k * (blur / 2 + 4))) + 1
    return size, int(math.ceil(size / 2 / k)) + 1


def optics_blur(camera, depth: float) -> float:
    """Blur diameter of Eq. 1 on the camera's pixels."""
    from .. import optics

    lens = camera.lens
    return float(optics.blur_diameter_px(depth, lens.focal_length, lens.f_number, lens.focus_distance,
                                         camera.sensor.pixel_pitch))


def write_mask_svg(result: DesignResult, settings: DesignSettings, svg: Path) -> Path:
    """The printable grid of ``result`` as an SVG of cells."""
    from ..io import atomic_path

    desc = (f"Designed for Z_f = {settings.focus:g} m, depths {settings.depth_min:g}-{settings.depth_max:g} m: "
            f"{settings.grid} x {settings.grid} grid from {settings.init}, seed {result.seed}.")
    with atomic_path(svg) as tmp:
        tmp.write_text(grid_svg(result.grid, "designed", desc))
    return svg


#: What :func:`write_design` writes into its folder, all together.
DESIGN_FILES = ("mask.svg", "mask.stl", "loss_curve.png", "evolution.png", "starts", "design.json")


def write_design(result: DesignResult, settings: DesignSettings, out: Path,
                 starts: list[DesignResult] = ()) -> dict[str, Path]:
    """mask.svg, mask.stl, loss_curve.png, evolution.png and design.json into ``out``; with
    several ``starts``, each one's mask as ``starts/seed-N.svg`` too (a run of one start
    removes that folder: an earlier run's starts are not candidates). They replace an
    earlier run's all together or not at all, so a design stopped while it writes leaves
    the folder as it was, never one run's mask beside another's STL."""
    from ..apertures import check_printability, export_stl, load_aperture
    from ..io import mark_output_folder, staged, write_json
    from .symmetry import tells_front_from_back

    with staged(out, DESIGN_FILES) as stage:
        svg = write_mask_svg(result, settings, stage / "mask.svg")
        aperture = load_aperture(svg)
        report = check_printability(aperture, settings.nozzle_mm)
        if not report.printable:
            raise RuntimeError(f"the projected mask is not printable: {report.summary()}")
        export_stl(aperture, stage / "mask.stl", nozzle_mm=settings.nozzle_mm)
        loss_curve(result, stage / "loss_curve.png")
        evolution_strip(result, stage / "evolution.png")
        if len(starts) > 1:  # this run's starts only: an earlier run's in the folder are not its candidates
            folder = mark_output_folder(stage / "starts")
            for r in starts:
                write_mask_svg(r, settings, folder / f"seed-{r.seed}.svg")
        write_json(stage / "design.json", {
            "settings": dataclasses.asdict(settings), "seed": result.seed, "held_out_l1_m": result.held_out_l1_m,
            "starts": [{"seed": r.seed, "held_out_l1_m": r.held_out_l1_m,
                        "open_fraction": float(r.grid.sum() / disc_cells(settings.grid)),
                        "grid": r.grid.astype(int).tolist()} for r in starts or [result]],
            "grid": result.grid.astype(int).tolist(),
            "start_grid": None if result.start is None else np.round(result.start, 3).tolist(),
            "open_fraction": aperture.open_fraction, "open_area_mm2": aperture.open_area_mm2,
            "printability": report.summary(), "tells_front_from_back": tells_front_from_back(aperture.raster(256)),
            "seconds": round(result.seconds, 1), "device": result.device,
            "final_l1_m": float(np.mean([r["l1_m"] for r in result.losses[-20:]])),
            "losses": result.losses})
    return {"svg": out / "mask.svg", "stl": out / "mask.stl", "loss": out / "loss_curve.png",
            "evolution": out / "evolution.png"}


def loss_curve(result: DesignResult, path: Path) -> Path:
    from .report import _plt, _save

    plt = _plt()
    steps = np.array([r["step"] for r in result.losses])
    l1 = np.array([r["l1_m"] for r in result.losses])
    window = min(20, len(l1))
    smooth = np.convolve(l1, np.ones(window) / window, mode="valid")
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(steps, 100 * l1, color="0.75", lw=0.8, label="L1 per step")
    ax.plot(steps[window - 1:], 100 * smooth, color="C0", label=f"mean of {window} steps")
    start = next((r["step"] for r in result.losses if r["stage"] == "design"), None)
    if start is not None:
        ax.axvline(start, color="k", ls="--", lw=0.8, label="mask optimised from here")
    ax.set_xlabel("step")
    ax.set_ylabel("L1 depth error on composed layouts (cm)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)
    return path


def evolution_strip(result: DesignResult, path: Path) -> Path:
    from .report import _plt, _save

    plt = _plt()
    items = [*result.snapshots, ("printed", result.grid.astype(float))]
    fig, axes = plt.subplots(1, len(items), figsize=(1.4 * len(items), 1.9), squeeze=False)
    for ax, (step, grid) in zip(axes[0], items):
        ax.imshow(grid, cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_title(f"step {step}" if step != "printed" else "printed", fontsize=8)
        ax.set_xticks([]), ax.set_yticks([])
    fig.suptitle("Mask transmission during the optimisation (white = open)", fontsize=9)
    fig.tight_layout()
    _save(fig, path)
    return path
