"""Motion sequences: the linear-intensity frames an event sensor integrates over a window.

Timestamps are chosen adaptively so that nothing in the image moves more than
``max_displacement`` pixels between consecutive frames: both the projected dots (which
slide over surfaces when the projector rides on the rig) and the surface points
themselves (their albedo texture modulates the dots) are tracked. Frames are
produced one at a time by a generator, so a consumer (a file writer, the event
emulator) never holds the whole sequence.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator

import numpy as np

from ..config import CameraConfig, require
from ..motion import Rig, Trajectory
from .camera import pixel_centres, pixel_directions, project
from .frame import FrameRenderer, LocalRays
from .projector import ProjectorConfig, dot_directions


@dataclasses.dataclass(frozen=True)
class SequenceConfig:
    """The accumulation window and how it is sampled in time."""

    window: float = 0.05
    """Length of the window, seconds (the paper accumulates events over 50 ms)."""
    start: float = 0.0
    """Time of the window's first frame on the trajectory, seconds (the motion phase)."""
    max_displacement: float = 1.0
    """Largest image motion between consecutive frames, pixels (adaptive sampling)."""
    fixed_rate: float = 0.0
    """If > 0, render at this frame rate (Hz) instead of adaptively."""
    max_frames: int = 2000
    """Refuse sequences that would need more frames than this."""

    def __post_init__(self) -> None:
        require(self.window > 0, "window", f"must be positive, got {self.window}")
        require(self.max_displacement > 0, "max_displacement", f"must be positive, got {self.max_displacement}")
        require(self.fixed_rate >= 0, "fixed_rate", f"must be >= 0, got {self.fixed_rate}")
        require(self.max_frames >= 2, "max_frames", f"must be at least 2, got {self.max_frames}")


@dataclasses.dataclass
class SequenceFrame:
    """One rendered frame."""

    index: int
    t: float
    image: np.ndarray  # (H, W) float32 linear intensity
    depth: np.ndarray  # (H, W) float32 z-depth, 0 = no return


class ImageMotion:
    """Where the dots and surface points appear in the image at any time.

    Dots: projector rays cast into the scene at time t, hit points projected into the
    camera at t. Surface points: a grid of pixels back-projected at the window start,
    fixed in the world, projected at t.
    """

    def __init__(self, renderer: FrameRenderer, trajectory: Trajectory, rig: Rig, projector: ProjectorConfig,
                 start: float, surface_stride: int = 4) -> None:
        self.renderer = renderer
        self.trajectory = trajectory
        self.rig = rig
        plane = dot_directions(projector)
        self.dots = LocalRays(np.concatenate([plane, np.ones((len(plane), 1))], axis=1))
        cam = renderer.camera
        pose = rig.camera_pose(trajectory, start).matrix
        depth = renderer.depth(pose)[::surface_stride, ::surface_stride]
        uv = pixel_centres(cam)[::surface_stride, ::surface_stride]
        rays = pixel_directions(cam, uv)
        local = rays[depth > 0] * depth[depth > 0][:, None]
        self.surface = local @ pose[:3, :3].T + pose[:3, 3]
        self._cache: dict[float, np.ndarray] = {}

    def dot_hits(self, t: float) -> np.ndarray:
        """(N, 3) world points where the dots land at time t (NaN where they miss)."""
        return self.dots.hit_points(self.renderer.scene, self.rig.projector_pose(self.trajectory, t).matrix)

    def image_points(self, t: float) -> np.ndarray:
        """(N, 2) pixel positions of dots and surface points at t (NaN when not in view)."""
        if t not in self._cache:
            cam = self.renderer.camera
            pose = self.rig.camera_pose(self.trajectory, t).matrix
            points = np.concatenate([self.dot_hits(t), self.surface], axis=0)
            uv, z = project(cam, pose, points)
            visible = (z > 0) & np.all(np.isfinite(uv), axis=1)
            visible &= (uv[:, 0] >= -2) & (uv[:, 0] <= cam.sensor.width + 2)
            visible &= (uv[:, 1] >= -2) & (uv[:, 1] <= cam.sensor.height + 2)
            uv[~visible] = np.nan
            self._cache[t] = uv
        return self._cache[t]

    def displacement(self, t0: float, t1: float) -> float:
        """Largest image motion, pixels, of anything visible at both times."""
        a, b = self.image_points(t0), self.image_points(t1)
        both = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
        if not both.any():
            return 0.0
        return float(np.max(np.linalg.norm(a[both] - b[both], axis=1)))


def adaptive_times(displacement: Callable[[float, float], float], start: float, window: float, max_px: float,
                   max_frames: int = 2000) -> np.ndarray:
    """Timestamps from ``start`` to ``start + window`` (both included) such that
    ``displacement(t_k, t_k+1) <= max_px`` for every step.

    The step grows by half after each accepted step and halves until it fits, so it
    follows the motion's speed (fast mid-swing, slow at the servo's turning points).
    """
    end = start + window
    times = [start]
    t, dt = start, window / 8
    floor = window * 1e-7
    while t < end - floor:
        dt = min(dt, end - t)
        while dt > floor and displacement(t, t + dt) > max_px:
            dt *= 0.5
        t = end if end - (t + dt) <= floor else t + dt
        times.append(t)
        if len(times) > max_frames:
            raise ValueError(f"the window needs more than {max_frames} frames at {max_px} px per frame")
        dt *= 1.5
    return np.asarray(times)


def fixed_times(start: float, window: float, rate: float) -> np.ndarray:
    """Timestamps at ``rate`` Hz over the window, the last one at its end."""
    count = max(int(np.ceil(window * rate - 1e-9)), 1)
    return start + np.linspace(0.0, window, count + 1)


class SequenceRenderer:
    """Frames of a scene under a rig trajectory, rendered one at a time.

    Args:
        renderer: a :class:`FrameRenderer` holding the scene, camera, mask, projector.
        trajectory: the rig's motion.
        rig: where the projector sits and whether it rides on the rig.
        projector: the projector config (for the dot directions the stepping tracks).
        config: window and sampling.
    """

    def __init__(self, renderer: FrameRenderer, trajectory: Trajectory, rig: Rig, projector: ProjectorConfig,
                 config: SequenceConfig) -> None:
        self.renderer = renderer
        self.trajectory = trajectory
        self.rig = rig
        self.config = config
        self.motion = ImageMotion(renderer, trajectory, rig, projector, config.start)

    @property
    def camera(self) -> CameraConfig:
        return self.renderer.camera

    def times(self) -> np.ndarray:
        cfg = self.config
        if cfg.fixed_rate > 0:
            return fixed_times(cfg.start, cfg.window, cfg.fixed_rate)
        return adaptive_times(self.motion.displacement, cfg.start, cfg.window, cfg.max_displacement, cfg.max_frames)

    def _move(self, t: float) -> None:
        self.renderer.set_poses(self.rig.camera_pose(self.trajectory, t).matrix,
                                self.rig.projector_pose(self.trajectory, t).matrix)

    def frames(self, times: np.ndarray | None = None) -> Iterator[SequenceFrame]:
        """Render each timestamp in turn (a generator: one frame in memory at a time)."""
        for index, (t, image) in enumerate(self.images(times)):
            yield SequenceFrame(index, t, image, self.renderer.depth())  # the pose of t, set by images()

    def images(self, times: np.ndarray | None = None) -> Iterator[tuple[float, np.ndarray]]:
        """(t, image) at each timestamp, without the depth maps :meth:`frames` casts too
        (a quarter of a bank frame's time; event frames need only the images)."""
        for t in self.times() if times is None else times:
            self._move(float(t))
            yield float(t), self.renderer.render()

    def depth_at(self, t: float) -> np.ndarray:
        """Ground-truth z-depth at time t (the training target is the mid-window depth)."""
        self._move(t)
        return self.renderer.depth()

    def mid_depth(self) -> np.ndarray:
        return self.depth_at(self.config.start + self.config.window / 2)


def write_sequence(sequence: SequenceRenderer, out_dir, *, times: np.ndarray | None = None,
                   metadata: dict | None = None,
                   on_frame: Callable[[SequenceFrame], None] | None = None) -> dict:
    """Render a sequence to a directory, frame by frame.

    Layout: ``frame_00000.exr`` ... (linear intensity, channel Y), ``depth_00000.exr`` ...
    (z-depth, metres, 0 = no return), ``depth_mid.exr`` (the depth at mid-window, the
    training target), ``timestamps.csv`` (``file,t_s``), ``preview.gif`` and
    ``sequence.json``. The directory appears whole when done (temporary name first).
    """
    from ..io import atomic_dir, write_exr, write_json
    from .preview import GifWriter

    times = sequence.times() if times is None else times
    with atomic_dir(out_dir) as tmp:
        gif = GifWriter()
        rows = ["file,t_s"]
        for frame in sequence.frames(times):
            name = f"frame_{frame.index:05d}.exr"
            write_exr(tmp / name, frame.image, header={"t_s": f"{frame.t:.9f}"})
            write_exr(tmp / f"depth_{frame.index:05d}.exr", frame.depth, header={"t_s": f"{frame.t:.9f}"})
            rows.append(f"{name},{frame.t:.9f}")
            gif.add(frame.image)
            if on_frame is not None:
                on_frame(frame)
        write_exr(tmp / "depth_mid.exr", sequence.mid_depth())
        (tmp / "timestamps.csv").write_text("\n".join(rows) + "\n")
        gif.save(tmp / "preview.gif")
        steps = [sequence.motion.displacement(a, b) for a, b in zip(times[:-1], times[1:])]
        meta = {
            "frames": len(times),
            "window_s": sequence.config.window,
            "start_s": sequence.config.start,
            "max_step_displacement_px": max(steps) if steps else 0.0,
            "t_s": [float(t) for t in times],
            **(metadata or {}),
        }
        write_json(tmp / "sequence.json", meta)
    return meta
