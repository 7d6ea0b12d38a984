"""The layered renderer: the coded image formed from a sharp image and its depth, layer by layer.

Mitsuba renders, per frame, the sharp pinhole image of the projected dots and the
z-depth along every pixel's chief ray. The sharp image is light-traced: projector and
pinhole are both delta, so each path from a dot to the camera is exact and the only
Monte Carlo error is how many paths a dot gets (the dot's energy, and where in its
pixel it lands). The paths are a fixed Sobol set (:mod:`optisim.render.lightpaths`),
the same in every frame, so the error rides with the dot instead of flickering; and it
is far lower than that of camera rays integrating sub-pixel dots over the pixel area
(measured on the box benchmark frame at 1.5 m, every dot traced: 16 random light paths
per pixel give a relative grain of 4 %, 16 stratified camera rays per pixel 17 % at
about the same cost; 2.2 % with the paths restricted to the dots in reach, below; the
coded frame at 4 Sobol paths per pixel 0.45 %).
The coded image is then formed as image formation with occlusion does:

* the pixels are split into depth layers, bins uniform in 1/Z (the blur diameter of
  Eq. 1 is linear in 1/Z), ``layer_step`` pixels of blur apart;
* each layer's light and its coverage are convolved with THE PSF of its depth,
  :func:`optisim.render.psf.analytic_psf` (the same PSF as the convolution bank's and
  every other path's), and composited back to front: what lies behind is attenuated
  by the blurred coverage of each nearer layer, and a near layer's blur spills across
  its silhouette over what lies behind;
* the light is scaled by the mask's open fraction, as the coded-aperture sensor does.

The sharp image and the depth are rendered ``margin`` pixels wider than the sensor on
every side (half the largest blur in view and the diffraction reach) and cropped after
the convolution, so light from dots just outside the view reaches the border pixels.

Light paths go only to the dots that can reach that view: the projector's field is
several times the camera's, and with one bounce (``max_depth = 2``) a dot outside the
view adds nothing to the image. The projector's texture keeps the dots that land within
a twentieth of the view's size beyond it at the first frame; a later frame that would
see any other dot widens the set (the grain is drawn anew once then).

The model is the ideal pupil mount (the mask in the lens plane, one PSF across the
field); the physical mount off axis changes the PSF across the field and is left to
the traced reference (``render.renderer = "traced"``).
"""

from __future__ import annotations

import dataclasses
import hashlib
import math

import numpy as np
from scipy import fft as sp_fft
from scipy import ndimage

from ..config import CameraConfig, SensorConfig
from ..errors import ConfigError
from ..optics import wave
from .camera import pixel_centres, pixel_directions, project
from .frame import FrameRenderer, LocalRays, RenderConfig
from .projector import ProjectorConfig, dot_texture
from .psf import PATCH_LOBES, PSFSpec, analytic_psf, aperture_raster

#: Layers less than this much blur apart (pixels) do not occlude each other: where the
#: relative blur is under a pixel, what a nearer surface hides of a farther one's light
#: cone lies within a pixel of its silhouette.
SEAM_BLUR_PX = 1.0

#: PSFs kept per process across frames and samples (one camera, mask and bin each).
_PSF_CACHE: dict[tuple, np.ndarray] = {}
_PSF_CACHE_SIZE = 1024


def blur_per_inverse_depth(camera: CameraConfig) -> float:
    """Pixels of signed blur diameter per m^-1 of inverse depth (Eq. 1 is linear in 1/Z):
    s(Z) = K (1/Z_f - 1/Z) with K = f^2 Z_f / (N (Z_f - f) p)."""
    lens = camera.lens
    f, zf = lens.focal_length, lens.focus_distance
    return f * f * zf / (lens.f_number * (zf - f) * camera.sensor.pixel_pitch)


def blur_px(camera: CameraConfig, depth: float) -> float:
    """Signed blur diameter in pixels at ``depth`` (positive beyond focus)."""
    return blur_per_inverse_depth(camera) * (1.0 / camera.lens.focus_distance - 1.0 / depth)


def layer_width(camera: CameraConfig, step_px: float) -> float:
    """Width of a depth layer in 1/Z, m^-1, for ``step_px`` pixels of blur change."""
    return step_px / blur_per_inverse_depth(camera)


def layer_depth(index: int, width: float) -> float:
    """The depth a layer is blurred at: its centre in 1/Z (layer 0 reaches infinity)."""
    return 1.0 / ((index + 0.5) * width)


def layer_indices(depth: np.ndarray, width: float) -> np.ndarray:
    """Layer of every pixel (-1 where nothing is hit): floor((1/Z) / width)."""
    hit = depth > 0
    inverse = np.divide(1.0, depth, out=np.zeros(depth.shape, np.float64), where=hit)
    return np.where(hit, np.floor(inverse / width), -1).astype(np.int64)


def diffraction_reach(camera: CameraConfig, stroke_width: float | None) -> int:
    """Pixels the diffraction lobes of strokes ``stroke_width`` metres wide reach around
    the geometric PSF (:data:`optisim.render.psf.PATCH_LOBES` of them, as the bank's
    patches hold); 0 when diffraction is off (``None``)."""
    if stroke_width is None:
        return 0
    lens = camera.lens
    return int(math.ceil(PATCH_LOBES * camera.wavelength * lens.sensor_distance / stroke_width
                         / camera.sensor.pixel_pitch))


def psf_size(camera: CameraConfig, depth: float, stroke_width: float | None) -> int:
    """Odd side of a PSF patch that holds the blur at ``depth`` and its diffraction."""
    half = abs(blur_px(camera, depth)) / 2 + diffraction_reach(camera, stroke_width) + 2
    return 2 * int(math.ceil(half)) + 1


def margin_px(camera: CameraConfig, near: float, stroke_width: float | None) -> int:
    """Pixels rendered beyond the border: half the largest blur from ``near`` to infinity
    and the diffraction's reach."""
    largest = max(abs(blur_px(camera, near)), abs(blur_per_inverse_depth(camera) / camera.lens.focus_distance))
    return int(math.ceil(largest / 2)) + diffraction_reach(camera, stroke_width) + 1


def open_fraction(mask: np.ndarray) -> float:
    """Open area of a mask raster over the area of its frame disc (what the sensor's
    pixels measure of the radiance)."""
    n = mask.shape[0]
    return float(mask.sum()) / (n * n) / (math.pi / 4)


def layer_psf(mask: np.ndarray, mask_key: str, camera: CameraConfig, index: int, width: float,
              stroke_width: float | None, aperture=None) -> np.ndarray:
    """THE PSF of layer ``index`` on ``camera``'s pixels (wave optics, or geometric when
    ``stroke_width`` is ``None``); cached per process, so frames and samples share it.

    Given the ``aperture``, its raster is the one :func:`~optisim.render.psf.aperture_raster`
    makes fine enough for the layer's depth, as the bank's PSFs have it (the same PSF in
    every path: the W's 256-cell raster blurs 1-1.7 % narrower at the sub-pixels' pitch);
    otherwise ``mask`` itself."""
    key = (mask_key, camera, index, width, stroke_width)  # mask_key names the aperture when given
    psf = _PSF_CACHE.get(key)
    if psf is None:
        depth = layer_depth(index, width)
        spec = PSFSpec(camera, size=psf_size(camera, depth, stroke_width), diffraction=stroke_width is not None)
        raster = mask if aperture is None else aperture_raster(aperture, spec, [depth])
        psf = analytic_psf(raster, spec, depth)
        if len(_PSF_CACHE) >= _PSF_CACHE_SIZE:
            _PSF_CACHE.clear()
        _PSF_CACHE[key] = psf
    return psf


def composite_layers(sharp: np.ndarray, layers: np.ndarray, psf_of, gap: int = 0) -> np.ndarray:
    """Back-to-front composition of depth layers, each blurred by its own PSF.

    Layer k (larger k = nearer) with light L_k = sharp * [layer == k] and coverage
    A_k = [layer == k]: C <- C * (1 - A_k * h_k) + L_k * h_k, from the farthest layer to
    the nearest, except that a layer does not cut the light of the ``gap`` layers just
    behind it. Those lie within ``gap`` blur steps of it, one surface across a seam
    between layers: a point there is not occluded by its neighbours, and cutting
    its light left a dark seam (half a dot's light, where a plane straddled two layers).
    Each convolution is done on the layer's bounding box grown by the PSF's reach, so a
    thin or small layer costs little.

    Args:
        sharp: (H, W) pinhole image.
        layers: (H, W) layer index per pixel, -1 for no return (no light, no cover).
        psf_of: layer index -> PSF (odd square, unit sum).
        gap: layers this close behind a layer are not occluded by it.
    """
    height, width = sharp.shape
    out = np.zeros((height, width), np.float64)
    recent: list[tuple[int, tuple[slice, slice], np.ndarray]] = []  # within ``gap`` of the current layer
    for k in np.unique(layers[layers >= 0]):
        while recent and recent[0][0] < k - gap:  # now farther than the gap: behind what comes next
            _, box, light = recent.pop(0)
            out[box] += light
        cover = layers == k
        psf = psf_of(int(k))
        r = psf.shape[0] // 2
        rows, cols = np.nonzero(cover.any(axis=1))[0], np.nonzero(cover.any(axis=0))[0]
        box = (slice(max(rows[0] - r, 0), min(rows[-1] + r + 1, height)),
               slice(max(cols[0] - r, 0), min(cols[-1] + r + 1, width)))
        c = cover[box].astype(np.float64)
        blurred_cover, blurred_light = blurred(np.stack([c, sharp[box] * c]), psf)
        out[box] *= 1.0 - np.clip(blurred_cover, 0.0, 1.0)
        recent.append((int(k), box, np.clip(blurred_light, 0.0, None)))
    for _, box, light in recent:
        out[box] += light
    return out


def blurred(images: np.ndarray, psf: np.ndarray) -> np.ndarray:
    """Each of ``images`` (N, H, W) convolved with ``psf`` (odd square), the centred H x W
    part (``fftconvolve(..., mode="same")``), the PSF transformed once for all of them: a
    layer's cover and light share it, a third less work than two convolutions."""
    h, w = images.shape[-2:]
    s = psf.shape[0]
    shape = (sp_fft.next_fast_len(h + s - 1, real=True), sp_fft.next_fast_len(w + s - 1, real=True))
    full = sp_fft.irfft2(sp_fft.rfft2(images, shape) * sp_fft.rfft2(psf, shape), shape)
    r = s // 2
    return full[..., r:r + h, r:r + w]


def widened(camera: CameraConfig, margin: int, supersample: int = 1) -> CameraConfig:
    """The same camera with ``margin`` more pixels on every side, each split into
    ``supersample`` x ``supersample`` (the same axis and field per pixel)."""
    s, k = camera.sensor, supersample
    sensor = SensorConfig(k * (s.width + 2 * margin), k * (s.height + 2 * margin), s.pixel_pitch / k)
    return dataclasses.replace(camera, sensor=sensor)


def sharp_render(render: RenderConfig, sharp_spp: int, k: int) -> RenderConfig:
    """The settings of a sharp (pinhole) image on k x k sub-pixels: light-traced, with
    ``sharp_spp`` light paths per sensor pixel whatever the supersampling."""
    return dataclasses.replace(render, integrator="ptracer", spp=max(1, round(sharp_spp / k**2)))


def binned(image: np.ndarray, k: int) -> np.ndarray:
    """Mean over k x k blocks (fine pixels back to sensor pixels)."""
    if k == 1:
        return image
    h, w = image.shape[0] // k, image.shape[1] // k
    return image.reshape(h, k, w, k).mean(axis=(1, 3))


#: Dots landing within this fraction of the view's larger side beyond it keep their light
#: paths (a window's motion seldom carries a dot farther; one that comes from farther
#: widens the set).
DOT_SLACK = 0.05
#: A texture blob wider than this many texels is not a dot: such textures are kept whole.
DOT_TEXELS = 32


class ProjectedDots:
    """The dots of a projector texture: which can reach a camera's view, and the texture
    with only those.

    Args:
        texture: (H, W) irradiance texture (dots: separate blobs).
        half_width: half-width of the texture's field on the unit plane, tan(fov_x / 2).
    """

    def __init__(self, texture: np.ndarray, half_width: float) -> None:
        self.texture = np.asarray(texture, dtype=np.float32)
        h, w = self.texture.shape
        self.labels, count = ndimage.label(self.texture > 0)
        boxes = np.array([[b[0].start, b[0].stop, b[1].start, b[1].stop] for b in ndimage.find_objects(self.labels)],
                         dtype=np.float64).reshape(-1, 4)
        self.dots = count > 0 and bool(np.all(np.maximum(boxes[:, 1] - boxes[:, 0], boxes[:, 3] - boxes[:, 2])
                                              <= DOT_TEXELS))
        texel = 2 * half_width / w
        # a dot's centre is its bounding box's (round dots; texel i spans [i, i + 1])
        x = (boxes[:, 2] + boxes[:, 3]) / 2 * texel - half_width
        y = (boxes[:, 0] + boxes[:, 1]) / 2 * texel - h * texel / 2
        self.rays = LocalRays(np.stack([x, y, np.ones_like(x)], axis=1)) if count else None
        self.keep = np.ones(count, dtype=bool)

    def landing(self, scene, camera: CameraConfig, camera_pose: np.ndarray, projector_pose: np.ndarray,
                slack_px: float) -> np.ndarray:
        """Which dots land within ``slack_px`` of ``camera``'s view (seen or not)."""
        points = self.rays.hit_points(scene, projector_pose)
        uv, z = project(camera, camera_pose, points)
        s = camera.sensor
        with np.errstate(invalid="ignore"):
            return ((z > 0) & (uv[:, 0] >= -slack_px) & (uv[:, 0] <= s.width + slack_px)
                    & (uv[:, 1] >= -slack_px) & (uv[:, 1] <= s.height + slack_px))

    def restricted(self) -> np.ndarray:
        """The texture with the kept dots only."""
        keep = np.concatenate([[False], self.keep])
        return np.where(keep[self.labels], self.texture, 0.0).astype(np.float32)


def check_layered(render: RenderConfig) -> None:
    """The layered model holds for the pupil mount only."""
    if render.mount.mode != "pupil":
        raise ConfigError("render.mount.mode: the layered renderer models the pupil mount only (the physical "
                          "mount's PSF changes off axis); set render.renderer = \"traced\" for it")


class LayeredRenderer:
    """A scene rendered sharp with its depth, then coded layer by layer.

    Same interface as :class:`~optisim.render.frame.FrameRenderer` (``camera``,
    ``scene``, ``set_poses``, ``render``, ``depth``), so sequences and samples use
    either. One Mitsuba scene is loaded (the widened pinhole camera) and moved between
    frames; the PSFs are computed once per layer.

    Args:
        shapes: Mitsuba shape dicts.
        camera: lens, focus and sensor.
        mask: (n, n) transmission raster of the aperture.
        projector: the dot projector.
        render: ``sharp_spp``, ``layer_step``, ``layer_near``, ``diffraction``, seed.
        camera_pose, projector_pose: initial 4x4 poses (OpenCV frames).
        texture: the projector's texture (default: its dot pattern).
        aperture: the :class:`~optisim.apertures.Aperture` ``mask`` rasters; each layer's
            PSF then takes a raster fine enough for its depth (:func:`layer_psf`), and
            the light is scaled by its exact open fraction.
    """

    def __init__(self, shapes: dict[str, dict], camera: CameraConfig, mask: np.ndarray, projector: ProjectorConfig,
                 render: RenderConfig, camera_pose: np.ndarray, projector_pose: np.ndarray,
                 texture: np.ndarray | None = None, aperture=None) -> None:
        check_layered(render)
        mask = np.asarray(mask, dtype=np.float32)
        if mask.ndim != 2 or mask.shape[0] != mask.shape[1] or mask.min() < 0 or mask.sum() <= 0:
            raise ValueError("mask must be a square (n, n) raster with some open area")
        self.camera = camera
        self.render_config = render
        self.mask = mask
        self.aperture = aperture
        self.mask_key = (aperture.sha256 if aperture is not None
                         else hashlib.sha256(mask.tobytes() + str(mask.shape).encode()).hexdigest())
        # the exact open area where it is known: the bank scales its walls by it
        self.open_fraction = aperture.open_fraction if aperture is not None else open_fraction(mask)
        self.stroke_width = wave.mean_stroke_width(mask, camera.lens.mask_diameter) if render.diffraction else None
        self.margin = margin_px(camera, render.layer_near, self.stroke_width)
        self.width = layer_width(camera, render.layer_step)
        self.seam_gap = int(round(SEAM_BLUR_PX / render.layer_step))  # layers apart that do not occlude
        k = self.supersample = render.supersample
        self.fine = widened(camera, self.margin, k)
        sharp = sharp_render(render, render.sharp_spp, k)
        texture = dot_texture(projector) if texture is None else texture
        self.sharp = FrameRenderer(shapes, self.fine, None, projector, sharp, camera_pose, projector_pose,
                                   texture=texture)
        self.scene = self.sharp.scene
        self.variant = self.sharp.variant
        self._rays = LocalRays(pixel_directions(camera, pixel_centres(camera)).reshape(-1, 3))
        self.projector_pose = np.asarray(projector_pose, dtype=np.float64)
        self.dots = ProjectedDots(texture, projector.half_extent[0])
        self.restrict = self.dots.dots and render.max_depth == 2  # inter-reflections need every dot
        if self.restrict:
            self._widen_dots(first=True)

    def set_poses(self, camera_pose: np.ndarray, projector_pose: np.ndarray) -> None:
        """Move camera and projector for the next frame; nothing recompiles."""
        self.projector_pose = np.asarray(projector_pose, dtype=np.float64)
        self.sharp.set_poses(camera_pose, projector_pose)

    def _landing(self, slack_px: float) -> np.ndarray:
        wide = widened(self.camera, self.margin)
        return self.dots.landing(self.scene, wide, self.sharp.camera_pose, self.projector_pose, slack_px)

    def _widen_dots(self, first: bool = False) -> None:
        """Keep the dots within reach of the view from the current poses (and those kept)."""
        s = widened(self.camera, self.margin).sensor
        reach = self._landing(DOT_SLACK * max(s.width, s.height))
        self.dots.keep = reach if first else self.dots.keep | reach
        self.sharp.set_texture(self.dots.restricted())

    def _crop(self, image: np.ndarray) -> np.ndarray:
        m = self.margin
        return image[m:image.shape[0] - m, m:image.shape[1] - m]

    def psf(self, index: int) -> np.ndarray:
        """THE PSF of layer ``index`` on the fine pixels."""
        return layer_psf(self.mask, self.mask_key, self.fine, index, self.width, self.stroke_width, self.aperture)

    def render(self) -> np.ndarray:
        """The (H, W) float32 coded image at the current poses."""
        if self.restrict and np.any(self._landing(2.0) & ~self.dots.keep):
            self._widen_dots()
        sharp = self.sharp.render().astype(np.float64)
        layers = layer_indices(self.sharp.depth(), self.width)
        coded = binned(composite_layers(sharp, layers, self.psf, self.seam_gap), self.supersample) * self.open_fraction
        return np.ascontiguousarray(self._crop(coded), dtype=np.float32)

    def depth(self, camera_pose: np.ndarray | None = None) -> np.ndarray:
        """(H, W) float32 z-depth along each sensor pixel's chief ray; 0 where nothing is hit."""
        pose = self.sharp.camera_pose if camera_pose is None else camera_pose
        return self._rays.depth(self.scene, pose, self.camera)


def grain(images: list[np.ndarray]) -> float:
    """Relative Monte Carlo grain of renders of one scene under different seeds:
    RMS over pixels of the per-pixel standard deviation over RMS of the mean image."""
    stack = np.stack([np.asarray(i, dtype=np.float64) for i in images])
    mean = stack.mean(axis=0)
    spread = stack.std(axis=0, ddof=1)
    return float(np.sqrt(np.mean(spread**2)) / np.sqrt(np.mean(mean**2)))
