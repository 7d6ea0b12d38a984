"""Dataset recipes: what to render, how many samples, which seeds (TOML, validated).

A recipe is one frozen dataclass tree; every field has a docstring, which is the
documentation of the TOML keys (``dataset/README.md`` lists them too). Two kinds:

``composed``
    The paper's training recipe: an event-frame bank of a planar wall at many depths
    (:mod:`.bank`) is composed into random depth layouts (:mod:`.compose`).
``rendered``
    End to end: a scene per sample (clutter, the box benchmark) rendered under the
    camera's motion, through the event emulator, into an event frame; the
    mid-window depth is the ground truth (:mod:`.rendered`).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Literal

import numpy as np

import optisim

from .. import __version__
from ..config import CameraConfig, apply_overrides, from_dict, library_file, load_toml, require, to_dict
from ..errors import ConfigError
from ..events import EmulatorConfig
from ..events.frames import REPRESENTATIONS, channels
from ..io import stable_hash
from ..motion import MotionConfig, Rig, ServoOscillation
from ..render.frame import RenderConfig
from ..render.projector import ProjectorConfig
from ..render.sequence import SequenceConfig

#: The repository's library of recipes; a bare name like "quick" means one of these.
RECIPES_DIR = Path(optisim.__file__).resolve().parents[1] / "dataset"


@dataclasses.dataclass(frozen=True)
class BankConfig:
    """The event-frame bank: the wall at many depths, several motion phases each."""

    depth_min: float = 0.55
    """Nearest wall depth, metres."""
    depth_max: float = 3.0
    """Farthest wall depth, metres."""
    depth_count: int = 24
    """Number of wall depths, spaced evenly in 1/Z: Eq. 1's blur and the projector's
    parallax are both linear in 1/Z, so every step changes them by the same amount."""
    phases: int = 16
    """Motion phases (window start times), one in each of as many equal parts of the
    motion's period and the same for every depth: the servo's speed varies over its
    swing, and so does the number of events; a sample draws one for all its depths.
    Too few leave the slow turns of the swing unseen, and few events read as far."""
    phase_span: float = -1.0
    """Window starts are drawn from [sequence.start, sequence.start + phase_span]
    seconds; -1 means one period of a servo motion (0 for other motions)."""
    speed_factors: tuple[float, ...] = (1.0,)
    """Trajectory speed-ups rendered (Remark 2: speed k over window T gives the event
    frame of speed 1 over k T); samples draw one."""
    renderer: Literal["convolution", "mitsuba"] = "convolution"
    """``convolution``: the wall's sharp dot image (rendered by Mitsuba through an
    ideal pinhole) convolved with the rendered PSF at the wall's depth, exact for a
    plane facing the camera in the pupil model, and free of aperture-sampling noise; on
    ``render.supersample`` x ``supersample`` sub-pixels, as the layered renderer forms
    rendered frames; ``mitsuba``: every frame by ``render``'s renderer through the coded
    sensor."""
    sharp_spp: int = 4
    """Light paths per pixel of the sharp (pinhole) frames of the convolution renderer
    (fixed Sobol paths, ``render.light_paths``: 4 leave less grain than 16 random ones)."""
    albedo: tuple[float, float] = (0.1, 0.9)
    """Range of the wall's near-infrared reflectance; each bank frame draws one,
    log-uniformly (equal brightness ratios equally often: the sensor sees log
    intensity). Far dots are dimmer (1/Z^2) and fire fewer events, so over a narrow
    range the dots' brightness predicts depth, and a network trained on it reads a dark
    surface as far and a bright one as near. The default spans dark paint to white paper
    (9x), wider than the rock-and-moss textures (0.2-0.6) the rendered scenes are
    covered in, so that brightness tells little of depth and the blur and parallax must."""
    seed: int = 0
    """Seed of the bank's renders and sensor noise (not the dataset's seed, so that
    datasets with other seeds share the bank)."""

    def __post_init__(self) -> None:
        require(self.depth_min > 0, "depth_min", f"must be positive, got {self.depth_min}")
        require(self.depth_max > self.depth_min, "depth_max",
                f"must exceed depth_min ({self.depth_min:g}), got {self.depth_max:g}")
        require(self.depth_count >= 2, "depth_count", f"must be at least 2, got {self.depth_count}")
        require(self.phases >= 1, "phases", f"must be at least 1, got {self.phases}")
        require(len(self.speed_factors) >= 1 and all(k > 0 for k in self.speed_factors), "speed_factors",
                f"must be positive numbers, got {self.speed_factors}")
        require(self.sharp_spp >= 1, "sharp_spp", f"samples per pixel must be >= 1, got {self.sharp_spp}")
        require(0 < self.albedo[0] <= self.albedo[1] <= 1, "albedo", f"must be 0 < low <= high <= 1, got {self.albedo}")

    @property
    def depths(self) -> np.ndarray:
        """The wall depths, metres, increasing, evenly spaced in 1/Z."""
        return 1.0 / np.linspace(1.0 / self.depth_min, 1.0 / self.depth_max, self.depth_count)


@dataclasses.dataclass(frozen=True)
class LayoutConfig:
    """Random depth layouts of composed samples."""

    depth_min: float = 0.6
    """Nearest depth of a shape, metres."""
    depth_max: float = 2.8
    """Farthest depth of a shape, metres."""
    depth_prior: str = "depth"
    """How a shape's depth is drawn over [depth_min, depth_max]: ``"depth"`` uniform in
    metres, the prior of the rendered evaluation scenes (objects placed uniformly in
    depth) and the weighting of an L1 loss in metres; ``"inverse"`` uniform in 1/Z (equal
    steps of blur and parallax), where shapes beyond 2 m are rare and the network learns
    the far end from a few samples."""
    shapes_min: int = 1
    """Fewest shapes per sample."""
    shapes_max: int = 6
    """Most shapes per sample."""
    size_min: float = 0.1
    """Smallest shape, as a fraction of the image height."""
    size_max: float = 0.9
    """Largest shape, as a fraction of the image height."""
    polygon: float = 0.4
    """Relative frequency of random polygons."""
    ellipse: float = 0.3
    """Relative frequency of ellipses."""
    slanted: float = 0.3
    """Relative frequency of slanted rectangles (depth varying across them)."""
    slant_max: float = 1.0
    """Largest depth change across a slanted shape, metres per image width."""
    background_wall: float = 0.3
    """Probability of a (possibly slanted) wall filling the view behind the shapes, at a
    depth uniform over [depth_min, depth_max]; otherwise the background is blank, no
    return, as in the paper."""

    def __post_init__(self) -> None:
        require(self.depth_min > 0, "depth_min", f"must be positive, got {self.depth_min}")
        require(self.depth_max > self.depth_min, "depth_max", "must exceed depth_min")
        require(self.depth_prior in ("depth", "inverse"), "depth_prior",
                f'must be "depth" or "inverse", got {self.depth_prior!r}')
        require(1 <= self.shapes_min <= self.shapes_max, "shapes_max", "need 1 <= shapes_min <= shapes_max")
        require(0 < self.size_min <= self.size_max, "size_max", "need 0 < size_min <= size_max")
        require(min(self.polygon, self.ellipse, self.slanted) >= 0 and self.polygon + self.ellipse + self.slanted > 0,
                "polygon", "shape frequencies must be >= 0 and not all zero")
        require(0 <= self.background_wall <= 1, "background_wall", "must be a probability")
        require(self.slant_max >= 0, "slant_max", "must be >= 0")


@dataclasses.dataclass(frozen=True)
class AugmentConfig:
    """Augmentations of composed samples."""

    noise_rate: float = 0.0
    """Extra sensor noise: Poisson events per pixel per second added to every pixel."""
    flip_horizontal: float = 0.0
    """Probability of a left-right flip. Valid only for left-right symmetric masks
    (a flip mirrors the PSF) and a projector with no left-right baseline (a flip
    mirrors the parallax and the shadows too); refused otherwise."""
    flip_vertical: float = 0.0
    """Probability of an up-down flip. A flip turns the W's far-side PSF into its
    near-side one, so keep 0 for masks that tell front from back focus; refused for a
    projector with an up-down baseline."""

    def __post_init__(self) -> None:
        require(self.noise_rate >= 0, "noise_rate", "must be >= 0")
        for name in ("flip_horizontal", "flip_vertical"):
            require(0 <= getattr(self, name) <= 1, name, "must be a probability")


@dataclasses.dataclass(frozen=True)
class ScenesConfig:
    """The scenes of rendered samples."""

    scene: str = "box_obstacle"
    """Scene name (scenes/) or TOML file."""
    distances: tuple[float, ...] = ()
    """If given, sample i sets ``distance_key`` to ``distances[i % len]``: the box
    benchmark's sweep; the value is stored as the sample's object distance."""
    distance_key: str = "objects.box.distance"
    """The scene key the distance sets."""
    reseed_layouts: bool = True
    """Draw the scene's random layouts (clutter, corridor) anew for every sample."""
    overrides: tuple[str, ...] = ()
    """Scene edits applied to every sample, ``key=value`` as on the command line."""
    max_depth: float = 3.5
    """Ground truth beyond this depth is not valid (no usable return)."""

    def __post_init__(self) -> None:
        require(all(d > 0 for d in self.distances), "distances", "must be positive")
        require(self.max_depth > 0, "max_depth", "must be positive")


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A dataset: optics, motion, sensor, and how samples are made."""

    name: str = "dataset"
    """Short name."""
    description: str = ""
    """What the dataset is for."""
    kind: Literal["composed", "rendered"] = "composed"
    """``composed`` (bank + layouts, the training set) or ``rendered`` (end to end)."""
    samples: int = 64
    """Number of samples."""
    shard_size: int = 16
    """Samples per shard file."""
    seed: int = 0
    """Seed of the samples: sample i is a pure function of (recipe, i)."""
    aperture: str = "w"
    """Aperture name (apertures/) or SVG/mesh file."""
    camera: CameraConfig = dataclasses.field(default_factory=lambda: CameraConfig.preset("small"))
    """Lens, focus distance, sensor (``preset = "small"`` or ``"full"``)."""
    projector: ProjectorConfig = dataclasses.field(default_factory=ProjectorConfig)
    """The dot projector."""
    rig: Rig = dataclasses.field(default_factory=Rig)
    """Projector baseline and mount."""
    motion: MotionConfig = dataclasses.field(default_factory=ServoOscillation)
    """Camera-rig motion (``kind = "servo" | "linear" | "keyframes"``)."""
    sequence: SequenceConfig = dataclasses.field(default_factory=SequenceConfig)
    """Accumulation window (``window``, default 50 ms) and frame sampling
    (``max_displacement``: the motion step per frame, pixels)."""
    warmup: float = 0.02
    """Seconds the sensor runs on the same motion before each window, its events not
    counted: every window starts from a running sensor, not a freshly reset one."""
    render: RenderConfig = dataclasses.field(default_factory=RenderConfig)
    """Integrator, samples per pixel, mask mount, Mitsuba variant."""
    events: EmulatorConfig = dataclasses.field(default_factory=EmulatorConfig)
    """Event sensor (``preset = "clean" | "default" | "noisy"`` plus overrides)."""
    representation: Literal["count", "polarity", "voxel"] = "count"
    """Event-frame representation (``count``: the paper's)."""
    bins: int = 5
    """Temporal bins of the ``voxel`` representation."""
    bank: BankConfig = dataclasses.field(default_factory=BankConfig)
    """The event-frame bank (composed recipes)."""
    layout: LayoutConfig = dataclasses.field(default_factory=LayoutConfig)
    """Random depth layouts (composed recipes)."""
    augment: AugmentConfig = dataclasses.field(default_factory=AugmentConfig)
    """Augmentations (composed recipes)."""
    scenes: ScenesConfig = dataclasses.field(default_factory=ScenesConfig)
    """Scenes (rendered recipes)."""

    def __post_init__(self) -> None:
        require(self.samples >= 1, "samples", f"must be at least 1, got {self.samples}")
        require(self.shard_size >= 1, "shard_size", f"must be at least 1, got {self.shard_size}")
        require(self.representation in REPRESENTATIONS, "representation", "unknown representation")
        require(self.bins >= 1, "bins", "must be at least 1")
        if self.kind == "composed":
            require(self.bank.depth_min <= self.layout.depth_min and self.layout.depth_max <= self.bank.depth_max,
                    "layout.depth_max",
                    f"layout depths [{self.layout.depth_min:g}, {self.layout.depth_max:g}] must lie within the bank's "
                    f"[{self.bank.depth_min:g}, {self.bank.depth_max:g}]")
        require(self.bank.depth_min > self.camera.lens.focal_length, "bank.depth_min", "must exceed the focal length")
        require(self.augment.noise_rate == 0 or self.representation != "voxel", "augment.noise_rate",
                "noise augmentation applies to the count and polarity representations")
        require(self.warmup >= 0, "warmup", f"must be >= 0, got {self.warmup}")
        bx, by, _ = self.rig.baseline
        # a mirror image reverses the projector's parallax and casts its shadows on the
        # other side: the image of a rig with the projector on the other side, not this one
        require(self.augment.flip_horizontal == 0 or bx == 0, "augment.flip_horizontal",
                f"a left-right flip mirrors the projector's baseline ({bx:g} m along x); set it to 0")
        require(self.augment.flip_vertical == 0 or by == 0, "augment.flip_vertical",
                f"an up-down flip mirrors the projector's baseline ({by:g} m along y); set it to 0")
        require(self.kind != "composed" or self.bank.renderer != "convolution" or self.render.mount.mode == "pupil",
                "bank.renderer", "the convolution bank is exact only for the pupil mount (one PSF per depth "
                "across the view); with render.mount.mode = \"physical\" set bank.renderer = \"mitsuba\"")
        if self.kind == "rendered":  # refused here, before a dataset directory exists
            from ..render.layered import check_layered

            if self.render.renderer == "layered":
                check_layered(self.render)

    @property
    def shard_count(self) -> int:
        return -(-self.samples // self.shard_size)

    @property
    def channels(self) -> int:
        return channels(self.representation, self.bins)


def load_recipe(name_or_path: str | Path, overrides: list[str] | tuple[str, ...] = ()) -> Recipe:
    """Read a recipe (a built-in name or a TOML file), apply ``--set`` overrides, validate.

    The aperture is resolved too, so an unknown one fails here, before any work.
    """
    from ..apertures import load_aperture

    path = library_file(name_or_path, RECIPES_DIR, "recipe")
    table = apply_overrides(load_toml(path), list(overrides))
    table.setdefault("name", path.stem)
    try:
        recipe = from_dict(Recipe, table)
    except ConfigError as err:
        raise ConfigError(f"{path}: {err}") from None
    load_aperture(recipe.aperture)
    return recipe


def recipe_hash(recipe: Recipe) -> str:
    """Hash of everything a dataset's bytes depend on: recipe, aperture file, version."""
    from ..apertures import load_aperture

    return stable_hash({"recipe": to_dict(recipe), "aperture_sha256": load_aperture(recipe.aperture).sha256,
                        "version": __version__})
