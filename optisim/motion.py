"""Camera-rig motion: rigid poses, trajectories over time, and the rig that carries the
camera and the dot projector.

World frame (project-wide): the rig's rest pose in the OpenCV camera convention,
metres: x right, y down, z forward along the optical axis, origin at the lens centre.
A :class:`Pose` maps rig coordinates to world coordinates, ``p_world = R p_rig + t``,
so a trajectory's pose at time t places the camera: its lens centre is at ``t`` and it
looks along ``R @ (0, 0, 1)``.

Trajectories are small frozen dataclasses (their own TOML configs) with one
vectorised method, :meth:`Trajectory.poses`:

- :class:`ServoOscillation`, the paper's data-collection rig: a servo rocks the camera
  about a pivot behind the lens;
- :class:`LinearTranslation`, a drone flying at constant velocity;
- :class:`Keyframes`, a smooth path through given poses;
- :class:`Scaled`, any of them played faster (:func:`scaled`, the paper's Remark 2).

Angles in configs are degrees (as a user writes them); internally radians.

Example:
    >>> servo = ServoOscillation(amplitude=1.0, frequency=1.0)
    >>> pose = servo.pose(0.25)                      # a quarter period: peak swing
    >>> round(float(np.degrees(servo.angle(0.25))), 6)
    1.0
    >>> np.allclose(pose.apply(servo.pivot), servo.pivot)   # the pivot stays put
    True
"""

from __future__ import annotations

import dataclasses
import functools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation, RotationSpline

from .config import apply_overrides, build, load_toml, pop_tag, require
from .errors import ConfigError, OptisimError

Vec3 = tuple[float, float, float]


# ---------------------------------------------------------------------------------
# Rotations and poses


def rotation_from_euler(angles: ArrayLike) -> np.ndarray:
    """Rotation matrix for Euler angles in degrees about the fixed x, y, z axes, applied
    in that order (R = Rz Ry Rx): the convention of every ``rotation`` in scene and
    motion files. Accepts (..., 3) and returns (..., 3, 3)."""
    angles = np.asarray(angles, dtype=np.float64)
    flat = Rotation.from_euler("xyz", angles.reshape(-1, 3), degrees=True).as_matrix()
    return flat.reshape(angles.shape[:-1] + (3, 3))


def rotation_about(axis: ArrayLike, angle: ArrayLike) -> np.ndarray:
    """Right-handed rotation by ``angle`` radians about the unit vector along ``axis``
    (Rodrigues' formula), vectorised over ``angle``: returns (..., 3, 3)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    angle = np.asarray(angle, dtype=np.float64)[..., None, None]
    k = np.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def rotation_angle(rotation: ArrayLike) -> np.ndarray:
    """Angle in radians of rotation matrices (..., 3, 3), from their trace."""
    rotation = np.asarray(rotation, dtype=np.float64)
    cos = (np.trace(rotation, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.arccos(np.clip(cos, -1.0, 1.0))


@dataclasses.dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform from rig to world coordinates, ``p_world = R p_rig + t``.

    Either one pose (rotation (3, 3), translation (3,)) or a batch of them (rotation
    (..., 3, 3), translation (..., 3)), as :meth:`Trajectory.poses` returns; batches
    broadcast in :meth:`apply` and ``@`` like numpy arrays. Stored as read-only float64.
    """

    rotation: np.ndarray
    """Rotation matrix R (..., 3, 3): columns are the rig's axes in world coordinates."""
    translation: np.ndarray
    """Translation t (..., 3): the rig origin (the lens centre) in world coordinates."""

    def __post_init__(self) -> None:
        rotation = np.array(self.rotation, dtype=np.float64)
        translation = np.array(self.translation, dtype=np.float64)
        if rotation.shape[-2:] != (3, 3) or translation.shape[-1:] != (3,):
            raise ValueError(f"Pose needs (..., 3, 3) and (..., 3), got {rotation.shape} and {translation.shape}")
        rotation.flags.writeable = translation.flags.writeable = False
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", translation)

    @classmethod
    def identity(cls) -> Pose:
        """The rest pose: rig frame = world frame."""
        return cls(np.eye(3), np.zeros(3))

    @classmethod
    def from_axis_angle(cls, axis: ArrayLike, angle: ArrayLike, pivot: ArrayLike = (0.0, 0.0, 0.0)) -> Pose:
        """Rotation by ``angle`` radians about the line through ``pivot`` along ``axis``
        (vectorised over ``angle``); the pivot is the fixed point: t = c - R c."""
        rotation = rotation_about(axis, angle)
        pivot = np.asarray(pivot, dtype=np.float64)
        return cls(rotation, pivot - rotation @ pivot)

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> Pose:
        """From homogeneous 4 x 4 matrices (..., 4, 4)."""
        matrix = np.asarray(matrix, dtype=np.float64)
        return cls(matrix[..., :3, :3], matrix[..., :3, 3])

    @property
    def shape(self) -> tuple[int, ...]:
        """Batch shape: () for a single pose."""
        return self.translation.shape[:-1]

    def __len__(self) -> int:
        if not self.shape:
            raise TypeError("a single Pose has no length")
        return self.shape[0]

    def __getitem__(self, index: Any) -> Pose:
        return Pose(self.rotation[index], self.translation[index])

    @property
    def matrix(self) -> np.ndarray:
        """Homogeneous 4 x 4 matrices (..., 4, 4), e.g. for ``mi.ScalarTransform4f``."""
        out = np.zeros(self.shape + (4, 4))
        out[..., :3, :3] = self.rotation
        out[..., :3, 3] = self.translation
        out[..., 3, 3] = 1.0
        return out

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: ``(a @ b).apply(p) == a.apply(b.apply(p))``."""
        if not isinstance(other, Pose):
            return NotImplemented
        rotation = self.rotation @ other.rotation
        translation = (self.rotation @ other.translation[..., None])[..., 0] + self.translation
        return Pose(rotation, translation)

    def inverse(self) -> Pose:
        """World to rig: R^T, -R^T t."""
        rt = np.swapaxes(self.rotation, -1, -2)
        return Pose(rt, -(rt @ self.translation[..., None])[..., 0])

    def apply(self, points: ArrayLike) -> np.ndarray:
        """Map points (..., 3) from rig to world coordinates."""
        return self.rotate(points) + self.translation

    def rotate(self, vectors: ArrayLike) -> np.ndarray:
        """Rotate direction vectors (..., 3): no translation."""
        vectors = np.asarray(vectors, dtype=np.float64)
        return (self.rotation @ vectors[..., None])[..., 0]

    def allclose(self, other: Pose, atol: float = 1e-9) -> bool:
        """Whether two poses (or batches) agree elementwise within ``atol``."""
        return bool(
            np.allclose(self.rotation, other.rotation, atol=atol, rtol=0)
            and np.allclose(self.translation, other.translation, atol=atol, rtol=0)
        )

    def __repr__(self) -> str:
        if self.shape:
            return f"Pose(batch of {self.shape})"
        angle = math.degrees(float(rotation_angle(self.rotation)))
        return f"Pose(rotation {angle:.4g} deg, translation {np.round(self.translation, 6).tolist()})"


# ---------------------------------------------------------------------------------
# Trajectories


def _vector(value: Sequence[float], key: str, *, nonzero: bool = False) -> None:
    require(len(value) == 3, key, f"expected 3 values, got {len(value)}")
    if nonzero:
        require(any(v != 0 for v in value), key, "must not be the zero vector")


@dataclasses.dataclass(frozen=True)
class Trajectory:
    """The rig's pose as a function of time. Subclasses implement :meth:`poses`.

    ``Trajectory.from_dict`` reads a ``[motion]`` table, choosing the subclass by its
    ``kind`` key, so configs can hold a trajectory field.
    """

    kind: str = dataclasses.field(default="", init=False)
    """Which trajectory this is; written by :func:`optisim.config.to_dict`."""

    @classmethod
    def from_dict(cls, data: Any, where: str = "") -> Trajectory:
        """Build the trajectory named by the table's ``kind`` ("servo", "linear",
        "keyframes" or "scaled")."""
        kind, table = pop_tag(data, "kind", TRAJECTORIES, where, "motion")
        return build(kind, table, where)

    def poses(self, times: ArrayLike) -> Pose:
        """Rig poses at ``times`` (seconds, any shape): a Pose batch of that shape."""
        raise NotImplementedError

    def pose(self, t: float) -> Pose:
        """The rig pose at time ``t`` seconds."""
        return self.poses(np.asarray(t, dtype=np.float64))

    def linear_speed(self, times: ArrayLike, dt: float = 1e-4) -> np.ndarray:
        """Speed of the lens centre, m/s (central difference over ``dt``)."""
        times = np.asarray(times, dtype=np.float64)
        ahead, behind = self.poses(times + dt), self.poses(times - dt)
        return np.linalg.norm(ahead.translation - behind.translation, axis=-1) / (2 * dt)

    def angular_speed(self, times: ArrayLike, dt: float = 1e-4) -> np.ndarray:
        """Angular speed of the rig, rad/s (central difference over ``dt``)."""
        times = np.asarray(times, dtype=np.float64)
        ahead, behind = self.poses(times + dt), self.poses(times - dt)
        relative = ahead.rotation @ np.swapaxes(behind.rotation, -1, -2)
        return rotation_angle(relative) / (2 * dt)


@dataclasses.dataclass(frozen=True)
class ServoOscillation(Trajectory):
    """The paper's data-collection rig: a servo rocks the camera back and forth about a
    pivot behind the lens, ``angle(t) = amplitude * sin(2 pi frequency t + phase)``.

    The defaults keep event frames readable. At the full 1280 x 720 preset a pixel
    subtends 4.86 um / 16.5 mm = 0.29 mrad, so the paper's "about 10 degrees at full
    speed" taken as 10 deg/s sweeps 590 px/s, 30 px per 50 ms frame. The peak angular
    speed of the swing is 2 pi f A: with A = 1 deg and f = 1 Hz it is 6.3 deg/s
    (0.11 rad/s), so a 50 ms window moves the image by 19 px at the fastest point of
    the swing (the rest pose, t = 0), 12 px on average over a period and a few pixels
    near the turning points: the range the event frames of the paper show. Rotation
    dominates: the 4 cm pivot offset adds a lens translation of 0.04 * angle, a
    parallax of 4 % of the rotation's image motion at 1 m.
    """

    kind: str = dataclasses.field(default="servo", init=False)
    amplitude: float = 1.0
    """Peak swing angle A, degrees (either side of the rest pose)."""
    frequency: float = 1.0
    """Oscillation frequency f, Hz."""
    phase: float = 0.0
    """Phase at t = 0, degrees; 0 starts at the rest pose at full speed."""
    pivot: Vec3 = (0.0, 0.0, -0.04)
    """The pivot in rig coordinates, metres; the default is 4 cm behind the lens."""
    axis: Vec3 = (0.0, 1.0, 0.0)
    """Rotation axis (any length); the default, y, is vertical: a left-right swing."""

    def __post_init__(self) -> None:
        require(self.amplitude >= 0, "amplitude", f"must be non-negative, got {self.amplitude}")
        require(self.frequency > 0, "frequency", f"must be positive, got {self.frequency}")
        _vector(self.pivot, "pivot")
        _vector(self.axis, "axis", nonzero=True)

    def angle(self, times: ArrayLike) -> np.ndarray:
        """Swing angle at ``times``, radians."""
        times = np.asarray(times, dtype=np.float64)
        phase = 2 * np.pi * self.frequency * times + math.radians(self.phase)
        return math.radians(self.amplitude) * np.sin(phase)

    def poses(self, times: ArrayLike) -> Pose:
        return Pose.from_axis_angle(self.axis, self.angle(times), self.pivot)


@dataclasses.dataclass(frozen=True)
class LinearTranslation(Trajectory):
    """A drone flying at constant velocity without turning: ``t(t) = start + v t``.

    The default sideways 0.1 m/s moves the image of a point at 1 m by 0.1 rad/s, i.e.
    17 px per 50 ms frame at full resolution (7 px at 2.5 m): like the servo's default.
    """

    kind: str = dataclasses.field(default="linear", init=False)
    velocity: Vec3 = (0.1, 0.0, 0.0)
    """Velocity in world coordinates, m/s (x right, y down, z forward)."""
    start: Vec3 = (0.0, 0.0, 0.0)
    """Lens-centre position at t = 0, metres."""

    def __post_init__(self) -> None:
        _vector(self.velocity, "velocity")
        _vector(self.start, "start")

    def poses(self, times: ArrayLike) -> Pose:
        times = np.asarray(times, dtype=np.float64)
        translation = np.asarray(self.start) + times[..., None] * np.asarray(self.velocity)
        return Pose(np.broadcast_to(np.eye(3), times.shape + (3, 3)), translation)


@dataclasses.dataclass(frozen=True)
class Keyframes(Trajectory):
    """A smooth path through key poses: a C2 cubic spline through the positions (zero
    velocity at the first and last key) and a C2 rotation spline (scipy's
    ``RotationSpline``) through the orientations. Before the first and after the last
    key the rig holds still."""

    kind: str = dataclasses.field(default="keyframes", init=False)
    times: tuple[float, ...] = ()
    """Key times, seconds, strictly increasing (at least two)."""
    positions: tuple[Vec3, ...] = ()
    """Lens-centre position at each key, metres, world coordinates."""
    rotations: tuple[Vec3, ...] = ()
    """Orientation at each key as Euler angles in degrees (x, then y, then z about the
    fixed axes); empty keeps the rest orientation throughout."""

    def __post_init__(self) -> None:
        n = len(self.times)
        require(n >= 2, "times", f"needs at least two keyframes, got {n}")
        require(all(b > a for a, b in zip(self.times, self.times[1:])), "times", "must be strictly increasing")
        require(len(self.positions) == n, "positions", f"needs one position per key time ({n}), got {len(self.positions)}")
        require(len(self.rotations) in (0, n), "rotations", f"needs one rotation per key time ({n}) or none, got {len(self.rotations)}")

    @functools.cached_property
    def _position_spline(self) -> CubicSpline:
        return CubicSpline(self.times, np.asarray(self.positions, dtype=np.float64), axis=0, bc_type="clamped")

    @functools.cached_property
    def _rotation_spline(self) -> RotationSpline | None:
        if not self.rotations:
            return None
        return RotationSpline(self.times, Rotation.from_euler("xyz", self.rotations, degrees=True))

    def poses(self, times: ArrayLike) -> Pose:
        times = np.clip(np.asarray(times, dtype=np.float64), self.times[0], self.times[-1])
        translation = self._position_spline(times)
        if self._rotation_spline is None:
            rotation = np.broadcast_to(np.eye(3), times.shape + (3, 3))
        else:
            rotation = self._rotation_spline(times.ravel()).as_matrix().reshape(times.shape + (3, 3))
        return Pose(rotation, translation)


@dataclasses.dataclass(frozen=True)
class Scaled(Trajectory):
    """``base`` played ``speed_factor`` times faster: ``pose(t) = base.pose(k t)``.

    The paper's Remark 2: event frames stay consistent when speed x accumulation time
    is constant, so a trajectory scaled by k pairs with an accumulation time dT / k.
    """

    kind: str = dataclasses.field(default="scaled", init=False)
    base: Trajectory = dataclasses.field(default_factory=ServoOscillation)
    """The trajectory being sped up (a ``[motion.base]`` table with its own kind)."""
    speed_factor: float = 1.0
    """Time-scale factor k > 0; 2 plays the motion twice as fast."""

    def __post_init__(self) -> None:
        require(self.speed_factor > 0, "speed_factor", f"must be positive, got {self.speed_factor}")

    def poses(self, times: ArrayLike) -> Pose:
        return self.base.poses(self.speed_factor * np.asarray(times, dtype=np.float64))


#: The type to give a ``[motion]`` field in a config: ``from_dict(MotionConfig, table)``
#: returns the trajectory that the table's ``kind`` names.
MotionConfig = Trajectory

TRAJECTORIES: dict[str, type[Trajectory]] = {
    "servo": ServoOscillation,
    "linear": LinearTranslation,
    "keyframes": Keyframes,
    "scaled": Scaled,
}


def scaled(trajectory: Trajectory, speed_factor: float) -> Trajectory:
    """``trajectory`` played ``speed_factor`` times faster (see :class:`Scaled`)."""
    if isinstance(trajectory, Scaled):
        return Scaled(trajectory.base, trajectory.speed_factor * float(speed_factor))
    return Scaled(trajectory, float(speed_factor))


def load_motion(spec: str | Path, overrides: Sequence[str] = ()) -> Trajectory:
    """The trajectory named by ``spec``: "servo" or "linear" (their defaults) or a TOML
    file with a ``[motion]`` table whose ``kind`` picks the trajectory.

    Args:
        spec: a built-in kind or a path to a TOML file.
        overrides: ``--set`` style ``motion.key=value`` edits applied before validation.

    Raises:
        OptisimError: one line naming the file and the offending key.
    """
    text = str(spec)
    if text in ("servo", "linear"):
        source, table = text, {"motion": {"kind": text}}
    else:
        path = Path(text)
        if path.suffix != ".toml" and not path.exists():
            raise OptisimError(f"motion {text!r}: expected 'servo', 'linear' or a TOML file")
        source, table = str(path), load_toml(path)
    table = apply_overrides(table, list(overrides))
    try:
        for key in table:
            require(key == "motion", key, "unknown key (a motion file holds one [motion] table)")
        require("motion" in table, "motion", "missing table ([motion] with a kind)")
        return Trajectory.from_dict(table["motion"], "motion.")
    except ConfigError as err:
        raise ConfigError(f"{source}: {err}") from None


# ---------------------------------------------------------------------------------
# The rig


@dataclasses.dataclass(frozen=True)
class Rig:
    """The camera and the dot projector, and how the projector is mounted.

    The camera is the rig: its pose is the trajectory's. The projector sits at a
    fixed offset from it, riding along or left behind in the world.
    """

    baseline: Vec3 = (0.05, 0.0, 0.0)
    """Projector centre in camera coordinates, metres; default 5 cm to the right."""
    projector_rotation: Vec3 = (0.0, 0.0, 0.0)
    """Projector orientation relative to the camera, Euler degrees (x, y, z about fixed
    axes); zero points it along the camera's optical axis."""
    projector_mount: Literal["rig", "world"] = "world"
    """"world": the projector stays where the rig put it at t = 0 (a projector on a
    tripod beside the paper's servo rig; the default, since a projector rocking with
    the camera keeps its dots almost still in the image of a plain wall and fires
    few events); "rig": it moves with the camera (a drone carrying its projector)."""

    def __post_init__(self) -> None:
        _vector(self.baseline, "baseline")
        _vector(self.projector_rotation, "projector_rotation")

    @property
    def projector_offset(self) -> Pose:
        """Projector-to-camera transform: projector coordinates to camera coordinates."""
        return Pose(rotation_from_euler(self.projector_rotation), self.baseline)

    def camera_pose(self, trajectory: Trajectory, times: ArrayLike) -> Pose:
        """Camera-to-world pose at ``times`` (scalar or array)."""
        return trajectory.poses(times)

    def projector_pose(self, trajectory: Trajectory, times: ArrayLike) -> Pose:
        """Projector-to-world pose at ``times`` (scalar or array)."""
        times = np.asarray(times, dtype=np.float64)
        if self.projector_mount == "rig":
            return trajectory.poses(times) @ self.projector_offset
        fixed = trajectory.pose(0.0) @ self.projector_offset
        return Pose(
            np.broadcast_to(fixed.rotation, times.shape + (3, 3)),
            np.broadcast_to(fixed.translation, times.shape + (3,)),
        )
