"""Rendering frames: the scene lit by the dot projector, seen by the coded-aperture camera.

:class:`FrameRenderer` loads one Mitsuba scene and keeps it: moving the camera or the
projector between frames changes opaque parameters only, so the kernels compiled for
the first frame are reused for every later one (the speed of motion sequences rests on
this). Every frame is rendered with the same sampler seed, so Monte Carlo noise is
frozen onto the light paths and moves with the scene instead of flickering, which
would fire spurious events.

:func:`scene_renderer` picks the renderer a :class:`RenderConfig` names. The default,
the layered renderer (:mod:`optisim.render.layered`), uses a FrameRenderer without a
mask for the sharp image and codes it layer by layer. The traced renderer, the
reference, is a FrameRenderer with the mask: its default integrator is Mitsuba's
particle tracer (``ptracer``): light paths start at the projector's dots, bounce once
off the scene and connect to the sensor through a sample of the mask, so every path
lands on the image of a dot. Camera-ray path tracing (``path``) is available but sees
a tiny dot behind a large blur only rarely.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from ..config import CameraConfig, require
from .camera import pixel_centres, pixel_directions
from .projector import (ProjectorConfig, ambient_dict, dot_texture, mitsuba_transform, projector_dict, projector_frame,
                        texture_tensor)
from .sensor import MaskMount, sensor_dict


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """How frames are rendered."""

    renderer: Literal["layered", "traced"] = "layered"
    """``layered``: the sharp pinhole image and depth, coded layer by layer with the PSF
    of each depth (:mod:`optisim.render.layered`: one PSF in every path, less grain at
    half the cost or less); ``traced``: every path through the coded-aperture sensor
    with ``integrator`` (the reference; the only one for the physical mount)."""
    integrator: Literal["ptracer", "path"] = "ptracer"
    """Traced renderer: ``ptracer`` (light tracing from the projector: clean dots) or ``path``."""
    spp: int = 64
    """Traced renderer: light paths per pixel for ``ptracer``, camera rays for ``path``."""
    sharp_spp: int = 4
    """Layered renderer: light paths per pixel of the sharp pinhole image. With the Sobol
    paths (``light_paths``), 4 leave a fifth of the grain that Mitsuba's particle tracer
    left at 16 (benchmarks/rendered.py)."""
    light_paths: Literal["sobol", "mitsuba"] = "sobol"
    """Pinhole (sharp) images with ``ptracer``: ``sobol``, a fixed scrambled-Sobol set of
    light paths traced with Mitsuba's parts, the projector's half kept while the
    projector stands still (:mod:`optisim.render.lightpaths`: the particle tracer's
    estimator, several times less grain at equal paths, a tenth of the time per frame);
    ``mitsuba``, Mitsuba's particle tracer itself. With ``max_depth`` > 2 or an ambient
    light, Mitsuba's is used."""
    layer_step: float = 0.1
    """Layered renderer: blur-diameter change between neighbouring depth layers, pixels.
    Beyond 2 m on the small camera 0.1 px of blur is some 5 cm of depth (Eq. 1), so a
    coarser step would blur a surface at a depth it is not at (0.4 px: up to 14 cm at
    2.3 m); finer costs little, the PSFs being cached."""
    layer_near: float = 0.25
    """Layered renderer: nearest depth the border margin is sized for, metres (light
    from surfaces nearer than this, outside the view, may miss the border pixels)."""
    supersample: int = 2
    """Layered renderer: sharp image, depth and PSFs on k x k sub-pixels, binned after
    the convolution (the sharp image's own pixel integration would otherwise blur
    each dot by one more pixel than the optics does)."""
    diffraction: bool = True
    """Layered renderer: wave-optics PSFs (:func:`~optisim.render.psf.analytic_psf`);
    ``false``: their ray-optics limit, the scaled mask (what the traced renderer sees)."""
    max_depth: int = 2
    """Longest path in vertices; 2 = one bounce (projector -> surface -> camera); 3 adds
    one inter-reflection."""
    seed: int = 0
    """Sampler seed, the same for every frame of a sequence."""
    mask_resolution: int = 256
    """Raster resolution of the mask the sensor samples."""
    mount: MaskMount = dataclasses.field(default_factory=MaskMount)
    """Where the mask sits in the lens."""
    variant: str = "auto"
    """Mitsuba variant: ``auto`` (CUDA if it works, else LLVM), ``cuda``, ``llvm``, ``scalar``."""

    def __post_init__(self) -> None:
        require(self.spp >= 1, "spp", f"must be at least 1, got {self.spp}")
        require(self.max_depth >= 2, "max_depth", f"must be at least 2 (one bounce), got {self.max_depth}")
        require(self.mask_resolution >= 8, "mask_resolution", f"must be at least 8, got {self.mask_resolution}")
        require(self.sharp_spp >= 1, "sharp_spp", f"must be at least 1, got {self.sharp_spp}")
        require(self.layer_step > 0, "layer_step", f"must be positive, got {self.layer_step}")
        require(1 <= self.supersample <= 8, "supersample", f"must be 1-8, got {self.supersample}")
        require(self.layer_near > 0, "layer_near", f"must be positive, got {self.layer_near}")


class FrameRenderer:
    """A loaded scene whose camera and projector poses change from frame to frame.

    Args:
        shapes: Mitsuba shape dicts (e.g. from :func:`optisim.render.scene.scene_shapes`).
        camera: lens, focus and sensor.
        mask: (n, n) transmission raster of the aperture, or ``None`` for an ideal
            pinhole (the sharp image).
        projector: the dot projector.
        render: integrator, samples, seed, mount.
        camera_pose: initial 4x4 camera-to-world (OpenCV frames).
        projector_pose: initial 4x4 projector-to-world.
    """

    def __init__(self, shapes: dict[str, dict], camera: CameraConfig, mask: np.ndarray | None, projector: ProjectorConfig,
                 render: RenderConfig, camera_pose: np.ndarray, projector_pose: np.ndarray,
                 texture: np.ndarray | None = None) -> None:
        import mitsuba as mi

        from .variant import use_variant

        self.variant = use_variant(render.variant)
        self.camera = camera
        self.render_config = render
        scene: dict = {
            "type": "scene",
            "integrator": {"type": render.integrator, "max_depth": render.max_depth},
            "sensor": sensor_dict(camera, mask, mount=render.mount, to_world=camera_pose, spp=render.spp,
                                  seed=render.seed),
            "projector": projector_dict(projector, projector_pose, dot_texture(projector) if texture is None else texture),
        }
        if (ambient := ambient_dict(projector)) is not None:
            scene["ambient"] = ambient
        for name in shapes:
            if name in scene:
                raise ValueError(f"shape name {name!r} clashes with a scene element")
        scene.update(shapes)
        self.scene = mi.load_dict(scene)
        self.sensor = self.scene.sensors()[0]
        self.params = mi.traverse(self.scene)
        self.camera_pose = np.asarray(camera_pose, dtype=np.float64)
        self.projector_pose = np.asarray(projector_pose, dtype=np.float64)
        self._chief_rays: LocalRays | None = None
        self.light_paths = None
        if (mask is None and render.integrator == "ptracer" and render.light_paths == "sobol"
                and render.max_depth == 2 and "ambient" not in scene):
            from .lightpaths import LightPaths

            self.light_paths = LightPaths(self.scene, self.sensor, camera.sensor.width, camera.sensor.height,
                                          render.spp, render.seed)

    def set_poses(self, camera_pose: np.ndarray, projector_pose: np.ndarray) -> None:
        """Move camera and projector (4x4 poses) for the next frame; nothing recompiles."""
        self.camera_pose = np.asarray(camera_pose, dtype=np.float64)
        self.sensor.set_pose(self.camera_pose)
        projector_pose = np.asarray(projector_pose, dtype=np.float64)
        if not np.array_equal(projector_pose, self.projector_pose):
            self.projector_pose = projector_pose
            self.params["projector.to_world"] = mitsuba_transform(projector_frame(projector_pose))
            self.params.update()
            if self.light_paths is not None:
                self.light_paths.forget()

    def set_texture(self, texture: np.ndarray) -> None:
        """Replace the projector's (H, W) irradiance texture."""
        self.params["projector.irradiance.data"] = texture_tensor(texture)
        self.params.update()
        if self.light_paths is not None:
            self.light_paths.forget()

    def render(self) -> np.ndarray:
        """The (H, W) float32 linear intensity image at the current poses."""
        import mitsuba as mi

        if self.light_paths is not None:
            return self.light_paths.image().astype(np.float32)
        cfg = self.render_config
        image = mi.render(self.scene, seed=cfg.seed, spp=cfg.spp)
        return np.array(image, dtype=np.float32)[..., 0]

    def depth(self, camera_pose: np.ndarray | None = None) -> np.ndarray:
        """(H, W) float32 z-depth along each pixel's chief ray; 0 where nothing is hit.

        Args:
            camera_pose: where to look from (default: the current camera pose); the
                sensor itself is not moved.
        """
        if self._chief_rays is None:
            self._chief_rays = LocalRays(pixel_directions(self.camera, pixel_centres(self.camera)).reshape(-1, 3))
        return self._chief_rays.depth(self.scene, self.camera_pose if camera_pose is None else camera_pose,
                                      self.camera)


class LocalRays:
    """A fixed bundle of ray directions in a local frame, cast from a moving origin.

    The directions live in drjit memory once and the pose enters as an opaque
    transform, so casting from a new pose reuses the compiled kernel.
    """

    def __init__(self, directions: np.ndarray) -> None:
        import drjit as dr
        import mitsuba as mi

        d = np.asarray(directions, dtype=np.float64)
        norm = np.linalg.norm(d, axis=1)
        d = (d / norm[:, None]).astype(np.float32)
        self.cos_theta = d[:, 2].astype(np.float64)
        self.directions = mi.Vector3f(*[mi.Float(np.ascontiguousarray(d[:, i])) for i in range(3)])
        dr.eval(self.directions)

    def cast(self, scene, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distances along the rays and hit flags, from the frame placed at ``pose``."""
        import drjit as dr
        import mitsuba as mi

        transform = mi.Transform4f(mi.Matrix4f(np.asarray(pose, dtype=np.float32)))
        dr.make_opaque(transform)
        ray = mi.Ray3f(transform @ mi.Point3f(0.0, 0.0, 0.0), transform @ self.directions)
        si = scene.ray_intersect(ray)
        return np.array(si.t, dtype=np.float64), np.array(si.is_valid(), dtype=bool)

    def depth(self, scene, pose: np.ndarray, camera: CameraConfig) -> np.ndarray:
        """(H, W) float32 z-depth of chief rays (the bundle of ``camera``'s pixel centres)."""
        t, hit = self.cast(scene, pose)
        z = np.where(hit, t * self.cos_theta, 0.0)
        return z.reshape(camera.sensor.height, camera.sensor.width).astype(np.float32)

    def hit_points(self, scene, pose: np.ndarray) -> np.ndarray:
        """(N, 3) world points where the rays land (NaN where they miss)."""
        t, hit = self.cast(scene, pose)
        d = np.stack([np.array(c, dtype=np.float64) for c in (self.directions.x, self.directions.y,
                                                                 self.directions.z)], axis=1)
        m = np.asarray(pose, dtype=np.float64)
        points = m[:3, 3] + (d * np.where(hit, t, 0.0)[:, None]) @ m[:3, :3].T
        points[~hit] = np.nan
        return points


def scene_renderer(scene, camera: CameraConfig, mask: np.ndarray | None, projector: ProjectorConfig,
                   render: RenderConfig, rig, trajectory=None, t: float = 0.0,
                   texture: np.ndarray | None = None, aperture=None):
    """The renderer ``render.renderer`` names (a :class:`FrameRenderer`, or a
    :class:`~optisim.render.layered.LayeredRenderer` for a mask with the layered one) for
    a :class:`~optisim.render.scene.Scene` with the rig at time ``t`` of ``trajectory``
    (the rest pose when there is none). Without a mask it renders the sharp image. The
    ``aperture`` that ``mask`` rasters lets the layered renderer raster it as finely as
    each layer's PSF needs."""
    from ..motion import LinearTranslation
    from .scene import scene_shapes
    from .variant import use_variant

    use_variant(render.variant)  # shapes are built with the variant's types
    if trajectory is None:
        trajectory = LinearTranslation(velocity=(0.0, 0.0, 0.0))
    poses = rig.camera_pose(trajectory, t).matrix, rig.projector_pose(trajectory, t).matrix
    if mask is not None and render.renderer == "layered":
        from .layered import LayeredRenderer

        return LayeredRenderer(scene_shapes(scene), camera, mask, projector, render, *poses, texture=texture,
                               aperture=aperture)
    return FrameRenderer(scene_shapes(scene), camera, mask, projector, render, *poses, texture=texture)
