"""The coded-aperture thin-lens camera as a Mitsuba sensor plugin.

Mitsuba's ``thinlens`` has only a round aperture. This sensor samples aperture points
in proportion to the mask's transmission (a discrete distribution over the mask raster,
exact for binary masks) and traces them through the pixel's point on the focus plane,
for camera rays (``path``) and, through :meth:`sample_direction`, for light tracing
(``ptracer``), which is what makes PSFs and dot images clean.

Two ways to place the mask (:class:`MaskMount`):

``pupil``
    The ideal model: the mask *is* the lens's aperture, in the plane of the thin lens.
    A point at depth Z images as the mask scaled to the blur diameter of Eq. 1.
``physical``
    Where the paper mounts it: ``offset`` behind the lens, ``thickness`` thick, behind a
    lens of clear aperture ``lens_aperture``. Each ray's segment between lens and sensor
    must pass the opening at the mask's front and back faces, and the lens rim. On axis
    this is the pupil model with the mask magnified by v' / (v' - offset) (v' the image
    distance of the point); off axis the two faces and the rim cut the bundle
    differently for every field point: vignetting and a PSF that changes across the
    field.

Coordinates: the camera frame is OpenCV's (x right, y down, z forward, see
:mod:`optisim.render.camera`), the lens centre at its origin. The mask raster's row 0
is the top and column 0 the left of the mask as seen from the sensor side, so a point
beyond focus images as the raster as stored (and rotated 180 degrees in front of focus).

Brightness is physical up to one constant: a pixel measures scene radiance times the
mask's open area over the area of the full frame disc (an open 9 mm mask measures the
radiance itself; the 1 mm pinhole 1/81 of it).
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Literal

import numpy as np

from ..config import CameraConfig, require

_SPECS: dict[str, _SensorSpec] = {}
_counter = itertools.count()


@dataclasses.dataclass(frozen=True)
class MaskMount:
    """Where and how the coded mask sits in the lens."""

    mode: Literal["pupil", "physical"] = "pupil"
    """``pupil``: the mask is the aperture, in the lens plane (the model of Eq. 1).
    ``physical``: a mask of real thickness mounted behind the lens."""
    offset: float = 0.002
    """Physical mode: distance of the mask's front face behind the lens's principal
    plane, metres (the paper mounts it at the rear of the lens)."""
    thickness: float = 0.0003
    """Physical mode: mask thickness, metres (the paper's masks are 0.3 mm)."""
    lens_aperture: float = 0.016 / 1.4
    """Physical mode: clear aperture diameter of the lens itself, metres (the paper's
    16 mm f/1.4 lens: 11.4 mm)."""

    def __post_init__(self) -> None:
        require(self.offset >= 0, "offset", f"must be >= 0, got {self.offset}")
        require(self.thickness >= 0, "thickness", f"must be >= 0, got {self.thickness}")
        require(self.lens_aperture > 0, "lens_aperture", f"must be positive, got {self.lens_aperture}")


@dataclasses.dataclass(frozen=True)
class _SensorSpec:
    camera: CameraConfig
    mask: np.ndarray  # (n, n) transmission in [0, 1]
    mount: MaskMount
    to_world: np.ndarray  # 4x4 camera-to-world
    pinhole: bool = False


def sensor_dict(camera: CameraConfig, mask: np.ndarray | None, *, mount: MaskMount = MaskMount(),
                to_world: np.ndarray | None = None, spp: int = 64, seed: int = 0,
                sample_border: bool = False) -> dict:
    """The Mitsuba dict of a coded-aperture sensor (the variant must be set first).

    Args:
        camera: lens, sensor and focus.
        mask: (n, n) transmission raster of the mask over its frame's bounding square,
            e.g. ``load_aperture("w").raster(256)``; ``None`` makes an ideal pinhole
            camera (every ray through the lens centre, radiance measured as is): the
            sharp reference image of a scene.
        mount: pupil or physical placement.
        to_world: 4x4 camera-to-world pose (OpenCV frames); identity by default.
        spp: samples per pixel (``path``) or light paths per pixel (``ptracer``).
        seed: sampler seed.
        sample_border: let the film collect splats that land outside it (for ptracer
            images whose PSF reaches beyond the border).
    """
    pinhole = mask is None
    mask = np.ones((1, 1), np.float32) if mask is None else np.asarray(mask, dtype=np.float32)
    if mask.ndim != 2 or mask.shape[0] != mask.shape[1]:
        raise ValueError(f"mask must be a square (n, n) raster, got shape {mask.shape}")
    if not np.all(np.isfinite(mask)) or mask.min() < 0 or mask.sum() <= 0:
        raise ValueError("mask must be finite, non-negative, with some open area")
    register_sensor()
    key = f"spec{next(_counter)}"
    pose = np.eye(4) if to_world is None else np.asarray(to_world, dtype=np.float64)
    _SPECS[key] = _SensorSpec(camera, mask, mount, pose, pinhole)
    return {
        "type": "coded_aperture",
        "spec": key,
        "film": {
            "type": "hdrfilm",
            "width": camera.sensor.width,
            "height": camera.sensor.height,
            "pixel_format": "luminance",
            "component_format": "float32",
            "rfilter": {"type": "box"},
            "sample_border": sample_border,
        },
        "sampler": {"type": "independent", "sample_count": spp, "seed": seed},
    }


_REGISTERED: set[str] = set()


def register_sensor() -> None:
    """Register the ``coded_aperture`` plugin for the active Mitsuba variant (once)."""
    import mitsuba as mi

    if mi.variant() in _REGISTERED:
        return
    cls = _make_sensor_class()
    mi.register_sensor("coded_aperture", lambda props: cls(props))
    _REGISTERED.add(mi.variant())


def set_pose(sensor, to_world: np.ndarray) -> None:
    """Move a loaded coded-aperture sensor without recompiling its kernels."""
    sensor.set_pose(np.asarray(to_world, dtype=np.float64))


def _make_sensor_class():
    """Define the plugin class against the active variant's types."""
    import drjit as dr
    import mitsuba as mi

    def opaque(value: float):
        return dr.opaque(mi.Float, float(value))

    class CodedApertureSensor(mi.Sensor):
        def __init__(self, props: mi.Properties) -> None:
            super().__init__(props)
            spec = _SPECS.pop(props["spec"])
            cam, mount = spec.camera, spec.mount
            self.m_needs_sample_3 = True
            self.spec = spec
            size = self.film().size()
            if (size[0], size[1]) != (cam.sensor.width, cam.sensor.height):
                raise ValueError("film size does not match the camera config")
            n = spec.mask.shape[0]
            self.n = n
            self.mask_flat = mi.Float(spec.mask.ravel())
            self.mask_dist = mi.DiscreteDistribution(spec.mask.ravel())
            frame = cam.lens.mask_diameter
            cell_area = (frame / n) ** 2
            self.open_area = float(spec.mask.sum()) * cell_area  # m^2 of the openings
            self.frame_area = math.pi * frame**2 / 4
            self.physical = mount.mode == "physical"
            self.pinhole = spec.pinhole
            v = cam.lens.sensor_distance
            w, h = cam.sensor.width, cam.sensor.height
            p = cam.sensor.pixel_pitch
            self.v = opaque(v)
            self.zf = opaque(cam.lens.focus_distance)
            self.f = opaque(cam.lens.focal_length)
            self.half_frame = opaque(frame / 2)
            self.cell = opaque(frame / n)
            self.sensor_w = opaque(w * p)
            self.sensor_h = opaque(h * p)
            self.resolution = mi.ScalarVector2f(w, h)
            # perspective normalisation: 1 / area of the image rectangle at unit distance
            self.normalization = opaque(v * v / (w * h * p * p))
            self.d_front = opaque(mount.offset)
            self.d_back = opaque(mount.offset + mount.thickness)
            self.lens_r2 = opaque((mount.lens_aperture / 2) ** 2)
            self.set_pose(spec.to_world)

        # -- pose -----------------------------------------------------------------
        def set_pose(self, matrix: np.ndarray) -> None:
            m = mi.Matrix4f(np.asarray(matrix, dtype=np.float32))
            self.to_world = mi.Transform4f(m)
            self.to_local = self.to_world.inverse()
            dr.make_opaque(self.to_world, self.to_local)

        # -- the mask ---------------------------------------------------------------
        def _sample_mask(self, sample: mi.Point2f, active):
            """A point on the mask plane (x, y), metres, in proportion to transmission."""
            idx, u = self.mask_dist.sample_reuse(sample.x, active)
            row = mi.Float(idx // self.n)
            col = mi.Float(idx % self.n)
            x = -self.half_frame + (col + u) * self.cell
            y = -self.half_frame + (row + sample.y) * self.cell
            return mi.Point2f(x, y)

        def _transmission(self, p: mi.Point2f, active):
            """Mask transmission at a point of the mask plane (nearest raster cell)."""
            col = dr.floor((p.x + self.half_frame) / self.cell)
            row = dr.floor((p.y + self.half_frame) / self.cell)
            inside = (col >= 0) & (col < self.n) & (row >= 0) & (row < self.n)
            idx = mi.UInt32(dr.clip(row, 0, self.n - 1)) * self.n + mi.UInt32(dr.clip(col, 0, self.n - 1))
            return dr.select(inside & active, dr.gather(mi.Float, self.mask_flat, idx, inside & active), 0.0)

        # -- camera rays (path tracing) -------------------------------------------
        def sample_ray(self, time, sample1, sample2, sample3, active=True):
            wavelengths, wav_weight = self.sample_wavelengths(dr.zeros(mi.SurfaceInteraction3f), sample1, active)
            # upright sensor position of the film sample, and its conjugate on the focus plane
            xs = (sample2.x - 0.5) * self.sensor_w
            ys = (sample2.y - 0.5) * self.sensor_h
            focus_p = mi.Point3f(xs * self.zf / self.v, ys * self.zf / self.v, self.zf)
            m = self._sample_mask(sample3, active)
            if self.pinhole:
                aperture_p = mi.Point3f(0.0, 0.0, 0.0)
                weight = mi.Float(1.0)
            elif not self.physical:
                aperture_p = mi.Point3f(m.x, m.y, 0.0)
                weight = self.open_area / self.frame_area
            else:
                # the real (inverted) sensor point S at z = -v; the ray S -> mask point -> lens
                sx, sy = -xs, -ys
                k = self.v / (self.v - self.d_front)
                ax = sx + (m.x - sx) * k
                ay = sy + (m.y - sy) * k
                kb = (self.v - self.d_back) / self.v
                back = mi.Point2f(sx + (ax - sx) * kb, sy + (ay - sy) * kb)
                passes = (self._transmission(back, active) > 0) & (ax * ax + ay * ay <= self.lens_r2)
                aperture_p = mi.Point3f(ax, ay, 0.0)
                weight = dr.select(passes, self.open_area * k * k / self.frame_area, 0.0)
            d = dr.normalize(mi.Vector3f(focus_p - aperture_p))
            ray = mi.Ray3f(self.to_world @ aperture_p, self.to_world @ d, time, wavelengths)
            return ray, wav_weight * weight

        def sample_ray_differential(self, time, sample1, sample2, sample3, active=True):
            ray, weight = self.sample_ray(time, sample1, sample2, sample3, active)
            return mi.RayDifferential3f(ray), weight

        # -- light tracing ------------------------------------------------------------
        def sample_direction(self, it, sample, active=True):
            ref = self.to_local @ it.p
            ds = dr.zeros(mi.DirectionSample3f)
            active = active & (ref.z > self.f * 1.0001)
            m = self._sample_mask(sample, active)
            if self.pinhole:
                aperture_p = mi.Point3f(0.0, 0.0, 0.0)
                area_factor = mi.Float(1.0)
                pdf_area = mi.Float(1.0)
            elif not self.physical:
                aperture_p = mi.Point3f(m.x, m.y, 0.0)
                area_factor = self.open_area / self.frame_area
                pdf_area = 1.0 / self.open_area  # per unit lens area, binary mask
            else:
                # image point X' of the reference point, at z = -v' behind the lens
                z = ref.z
                vp = self.f * z / (z - self.f)
                xi, yi = -ref.x * vp / z, -ref.y * vp / z
                s = self.d_front / vp
                ax = (m.x - xi * s) / (1.0 - s)
                ay = (m.y - yi * s) / (1.0 - s)
                sb = self.d_back / vp
                back = mi.Point2f(ax + (xi - ax) * sb, ay + (yi - ay) * sb)
                passes = (self._transmission(back, active) > 0) & (ax * ax + ay * ay <= self.lens_r2)
                active = active & passes
                aperture_p = mi.Point3f(ax, ay, 0.0)
                area_factor = self.open_area / (dr.square(1.0 - s) * self.frame_area)
                pdf_area = dr.square(1.0 - s) / self.open_area
            local_d = ref - aperture_p
            dist = dr.norm(local_d)
            inv_dist = dr.rcp(dist)
            local_d *= inv_dist
            ct = local_d.z
            inv_ct = dr.rcp(ct)
            # where the ray meets the focus plane; its conjugate is the film position
            focus_p = aperture_p + local_d * (self.zf * inv_ct)
            u = focus_p.x * self.v / self.zf / self.sensor_w + 0.5
            v = focus_p.y * self.v / self.zf / self.sensor_h + 0.5
            valid = active & (ct > 0) & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
            importance = self.normalization * inv_ct * inv_ct * inv_ct
            ds.uv = mi.Point2f(u, v) * self.resolution
            ds.p = self.to_world @ aperture_p
            ds.d = (ds.p - it.p) * inv_dist
            ds.dist = dist
            ds.n = self.to_world @ mi.Normal3f(0, 0, 1)
            # a pinhole is a delta in position: its pdf is 1, as for Mitsuba's perspective camera
            solid_angle_pdf = pdf_area if self.pinhole else pdf_area * dist * dist * inv_ct
            ds.pdf = dr.select(valid, solid_angle_pdf, 0.0)
            ds.delta = False
            weight = dr.select(valid, importance * inv_dist * inv_dist * area_factor, 0.0)
            return ds, mi.Spectrum(weight)

        def pdf_direction(self, it, ds, active=True):
            return mi.Float(0.0)

        def eval_direction(self, it, ds, active=True):
            return mi.Spectrum(0.0)

        def sample_position(self, time, sample, active=True):
            raise NotImplementedError("coded_aperture: sample_position is not used by path or ptracer")

        def pdf_position(self, ps, active=True):
            return mi.Float(0.0)

        def eval(self, si, active=True):
            return mi.Spectrum(0.0)

        def bbox(self):
            p = np.asarray(self.spec.to_world)[:3, 3]
            return mi.ScalarBoundingBox3f(mi.ScalarPoint3f(*p), mi.ScalarPoint3f(*p))

        def traverse(self, callback):
            pass

        def parameters_changed(self, keys):
            pass

        def to_string(self):
            cam = self.spec.camera
            mode = "pinhole" if self.pinhole else self.spec.mount.mode
            return (f"CodedApertureSensor[mode={mode}, f={cam.lens.focal_length}, "
                    f"Z_f={cam.lens.focus_distance}, {cam.sensor.width}x{cam.sensor.height}]")

    return CodedApertureSensor
