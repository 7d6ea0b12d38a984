"""Camera geometry shared by the renderer and its checks (numpy, no Mitsuba).

Frames: the world and the camera use the OpenCV convention, x right, y down, z forward
along the optical axis, metres; the world frame is the rig's rest pose, so the camera
at rest has the identity pose. Pixel coordinates are continuous, (u, v) = (0, 0) at the
top-left corner of the top-left pixel, u to the right, v down; pixel (i, j) has its
centre at (j + 0.5, i + 0.5).

The image is the thin lens's, read out upright: a pixel sees along the chief ray
through the lens centre and the point x_s / v * Z on the plane at depth Z, where
x_s = (u - W/2) * pitch is its position on the sensor and v the sensor distance.
"""

from __future__ import annotations

import numpy as np

from ..config import CameraConfig


def pixel_centres(camera: CameraConfig) -> np.ndarray:
    """(H, W, 2) continuous (u, v) coordinates of every pixel centre."""
    w, h = camera.sensor.width, camera.sensor.height
    u, v = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return np.stack([u, v], axis=-1)


def pixel_directions(camera: CameraConfig, uv: np.ndarray) -> np.ndarray:
    """Camera-frame chief-ray directions (..., 3), not normalised, with z = 1."""
    uv = np.asarray(uv, dtype=np.float64)
    scale = camera.sensor.pixel_pitch / camera.lens.sensor_distance
    x = (uv[..., 0] - camera.sensor.width / 2) * scale
    y = (uv[..., 1] - camera.sensor.height / 2) * scale
    return np.stack([x, y, np.ones_like(x)], axis=-1)


def project(camera: CameraConfig, camera_to_world: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points to continuous pixel coordinates along chief rays.

    Returns:
        ``(uv, depth)``: (N, 2) pixel coordinates and (N,) z-depth in the camera frame
        (points behind the lens get depth <= 0 and meaningless uv).
    """
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    m = np.asarray(camera_to_world, dtype=np.float64)
    local = (points - m[:3, 3]) @ m[:3, :3]  # R^T (p - t)
    z = local[:, 2]
    scale = camera.lens.sensor_distance / camera.sensor.pixel_pitch
    with np.errstate(divide="ignore", invalid="ignore"):
        u = camera.sensor.width / 2 + local[:, 0] / z * scale
        v = camera.sensor.height / 2 + local[:, 1] / z * scale
    return np.stack([u, v], axis=-1), z


def plane_depth(camera: CameraConfig, camera_to_world: np.ndarray, point: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Analytic (H, W) z-depth of the plane through ``point`` with ``normal`` (world).

    Pixels whose chief ray misses the plane (parallel, or behind the lens) get 0.
    """
    m = np.asarray(camera_to_world, dtype=np.float64)
    d_local = pixel_directions(camera, pixel_centres(camera))
    d_world = d_local @ m[:3, :3].T
    n = np.asarray(normal, dtype=np.float64)
    denom = d_world @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = ((np.asarray(point) - m[:3, 3]) @ n) / denom  # z-depth, since d_local.z == 1
    return np.where(np.isfinite(t) & (t > 0), t, 0.0)
