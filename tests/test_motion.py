"""Rig motion: pose algebra, the servo pivot, drone translation, keyframe splines,
time scaling (Remark 2), the camera/projector rig and motion files."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from optisim.config import CameraConfig, from_dict, to_dict
from optisim.errors import ConfigError, OptisimError
from optisim.motion import (
    Keyframes,
    LinearTranslation,
    MotionConfig,
    Pose,
    Rig,
    ServoOscillation,
    Trajectory,
    load_motion,
    rotation_about,
    rotation_angle,
    rotation_from_euler,
    scaled,
)


def random_pose(rng: np.random.Generator) -> Pose:
    return Pose.from_axis_angle(rng.normal(size=3), rng.uniform(-np.pi, np.pi), rng.normal(size=3))


def optical_axis_yaw(pose: Pose) -> np.ndarray:
    """Yaw of the camera's optical axis (about y, towards +x), radians."""
    axis = pose.rotate([0.0, 0.0, 1.0])
    return np.arctan2(axis[..., 0], axis[..., 2])


# ---------------------------------------------------------------------------------
# Rotations and poses


def test_rotation_about_is_right_handed_and_orthonormal():
    rz = rotation_about([0, 0, 2.0], math.pi / 2)
    np.testing.assert_allclose(rz @ [1, 0, 0], [0, 1, 0], atol=1e-12)  # x -> y about z
    rng = np.random.default_rng(1)
    r = rotation_about(rng.normal(size=3), rng.uniform(-3, 3, size=5))
    np.testing.assert_allclose(r @ np.swapaxes(r, -1, -2), np.broadcast_to(np.eye(3), (5, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)


def test_euler_convention_is_x_then_y_then_z_about_fixed_axes():
    angles = np.array([20.0, -35.0, 50.0])
    rx, ry, rz = (rotation_about(axis, math.radians(a)) for axis, a in zip(np.eye(3), angles))
    np.testing.assert_allclose(rotation_from_euler(angles), rz @ ry @ rx, atol=1e-12)
    # 90 degrees about y turns the optical axis (z) to the right (x).
    np.testing.assert_allclose(rotation_from_euler([0, 90, 0]) @ [0, 0, 1], [1, 0, 0], atol=1e-12)


def test_pose_composition_and_inverse_identities():
    rng = np.random.default_rng(7)
    a, b, c = (random_pose(rng) for _ in range(3))
    points = rng.normal(size=(10, 3))
    np.testing.assert_allclose((a @ b).apply(points), a.apply(b.apply(points)), atol=1e-12)
    assert ((a @ b) @ c).allclose(a @ (b @ c))
    assert (a @ a.inverse()).allclose(Pose.identity())
    assert (a.inverse() @ a).allclose(Pose.identity())
    assert (a @ b).inverse().allclose(b.inverse() @ a.inverse())
    np.testing.assert_allclose(a.inverse().apply(a.apply(points)), points, atol=1e-12)
    homogeneous = np.c_[points, np.ones(len(points))] @ a.matrix.T
    np.testing.assert_allclose(homogeneous[:, :3], a.apply(points), atol=1e-12)
    assert Pose.from_matrix(a.matrix).allclose(a)


def test_pose_batches_match_single_poses():
    rng = np.random.default_rng(3)
    singles = [random_pose(rng) for _ in range(4)]
    batch = Pose(np.stack([p.rotation for p in singles]), np.stack([p.translation for p in singles]))
    point = rng.normal(size=3)
    other = random_pose(rng)
    assert len(batch) == 4 and batch.shape == (4,)
    for i, single in enumerate(singles):
        np.testing.assert_allclose(batch.apply(point)[i], single.apply(point), atol=1e-12)
        assert (batch @ other)[i].allclose(single @ other)
        assert batch.inverse()[i].allclose(single.inverse())


def test_pose_is_immutable():
    pose = Pose.identity()
    with pytest.raises(ValueError):
        pose.translation[0] = 1.0


# ---------------------------------------------------------------------------------
# Servo oscillation


def test_servo_pivot_stays_fixed_and_lens_moves_on_a_circle():
    servo = ServoOscillation(amplitude=10.0, frequency=2.0, pivot=(0.0, 0.0, -0.04))
    times = np.linspace(0, 1, 101)
    poses = servo.poses(times)
    pivot = np.array(servo.pivot)
    np.testing.assert_allclose(poses.apply(pivot), np.broadcast_to(pivot, (101, 3)), atol=1e-12)
    lens = poses.translation  # the rig origin, the lens centre, in the world
    np.testing.assert_allclose(np.linalg.norm(lens - pivot, axis=1), 0.04, atol=1e-12)
    np.testing.assert_allclose(lens[:, 1], 0.0, atol=1e-12)  # the circle lies in the plane normal to y
    # Chord from the rest position: 2 r sin(theta / 2).
    chord = np.linalg.norm(lens, axis=1)
    np.testing.assert_allclose(chord, 2 * 0.04 * np.abs(np.sin(servo.angle(times) / 2)), atol=1e-12)
    assert np.ptp(lens[:, 0]) > 0.01  # it really moves


def test_servo_angle_follows_the_sine_at_known_times():
    amplitude, f = 3.0, 1.5
    servo = ServoOscillation(amplitude=amplitude, frequency=f, phase=0.0)
    period = 1 / f
    times = np.array([0, period / 4, period / 2, 3 * period / 4, period])
    expected = np.radians(amplitude) * np.array([0, 1, 0, -1, 0])
    np.testing.assert_allclose(servo.angle(times), expected, atol=1e-12)
    # The pose itself turns the optical axis by that angle about y (positive: to +x).
    np.testing.assert_allclose(optical_axis_yaw(servo.poses(times)), expected, atol=1e-12)
    shifted = ServoOscillation(amplitude=amplitude, frequency=f, phase=90.0)
    np.testing.assert_allclose(shifted.angle(0.0), np.radians(amplitude), atol=1e-12)
    # Peak angular speed 2 pi f A at the rest pose, zero at the turning point.
    assert servo.angular_speed(0.0) == pytest.approx(2 * np.pi * f * np.radians(amplitude), rel=1e-6)
    assert servo.angular_speed(period / 4) == pytest.approx(0.0, abs=1e-3)


def test_servo_default_moves_the_image_a_readable_amount_per_event_frame():
    camera = CameraConfig.preset("full")
    pixel_angle = camera.sensor.pixel_pitch / camera.lens.sensor_distance
    servo = ServoOscillation()
    window = 0.05
    starts = np.linspace(0, 1 / servo.frequency, 200, endpoint=False)
    swept = np.abs(servo.angle(starts + window) - servo.angle(starts)) / pixel_angle
    assert 15 <= swept.max() <= 25, swept.max()  # at full speed: under ~20 px
    assert 8 <= swept.mean() <= 15, swept.mean()
    assert swept.min() < 5


# ---------------------------------------------------------------------------------
# Linear translation and keyframes


def test_linear_translation_is_v_t():
    drone = LinearTranslation(velocity=(0.2, -0.1, 1.5), start=(0.0, 0.0, 0.3))
    times = np.array([0.0, 0.5, 2.0])
    poses = drone.poses(times)
    np.testing.assert_allclose(poses.translation, np.array([0, 0, 0.3]) + times[:, None] * [0.2, -0.1, 1.5])
    np.testing.assert_allclose(poses.rotation, np.broadcast_to(np.eye(3), (3, 3, 3)))
    assert drone.linear_speed(1.0) == pytest.approx(np.linalg.norm([0.2, -0.1, 1.5]), rel=1e-9)
    assert drone.angular_speed(1.0) == pytest.approx(0.0, abs=1e-9)


KEYS = Keyframes(
    times=(0.0, 1.0, 2.5, 3.0),
    positions=((0, 0, 0), (0.3, 0.0, 0.5), (0.1, -0.2, 1.5), (0.0, 0.0, 2.0)),
    rotations=((0, 0, 0), (0, 15, 0), (5, -10, 0), (0, 0, 20)),
)


def test_keyframes_pass_through_their_keys():
    for t, position, euler in zip(KEYS.times, KEYS.positions, KEYS.rotations):
        pose = KEYS.pose(t)
        np.testing.assert_allclose(pose.translation, position, atol=1e-12)
        np.testing.assert_allclose(pose.rotation, rotation_from_euler(euler), atol=1e-9)


def _velocity(traj: Trajectory, t: float, h: float) -> np.ndarray:
    return (traj.pose(t + h).translation - traj.pose(t - h).translation) / (2 * h)


def _angular_velocity(traj: Trajectory, t: float, h: float) -> np.ndarray:
    relative = traj.pose(t + h).rotation @ traj.pose(t - h).rotation.T
    skew = (relative - relative.T) / 2  # sin(angle) * [axis]_x
    return np.array([skew[2, 1], skew[0, 2], skew[1, 0]]) / (2 * h)


@pytest.mark.parametrize("key", [1.0, 2.5])
def test_keyframes_are_smooth_across_interior_keys(key):
    # Velocities just before and after a key agree to O(h): no kink. A piecewise-linear
    # path through the same keys jumps by ~1 m/s here.
    for h in (1e-3, 1e-4):
        before, after = _velocity(KEYS, key - 2 * h, h), _velocity(KEYS, key + 2 * h, h)
        assert np.linalg.norm(after - before) < 20 * h
        w_before, w_after = _angular_velocity(KEYS, key - 2 * h, h), _angular_velocity(KEYS, key + 2 * h, h)
        assert np.linalg.norm(w_after - w_before) < 50 * h
    assert np.linalg.norm(_velocity(KEYS, key, 1e-4)) > 0.1  # it does move through the key


def test_keyframes_start_and_end_at_rest_and_hold_outside():
    assert np.linalg.norm(_velocity(KEYS, KEYS.times[0] + 1e-4, 1e-5)) < 1e-3
    assert KEYS.pose(-1.0).allclose(KEYS.pose(0.0))
    assert KEYS.pose(10.0).allclose(KEYS.pose(3.0))


def test_keyframes_reject_bad_keys():
    with pytest.raises(ConfigError, match="times"):
        Keyframes(times=(0.0, 0.0), positions=((0, 0, 0), (1, 0, 0)))
    with pytest.raises(ConfigError, match="positions"):
        Keyframes(times=(0.0, 1.0), positions=((0, 0, 0),))


# ---------------------------------------------------------------------------------
# Remark 2: time scaling


@pytest.mark.parametrize("base", [ServoOscillation(amplitude=2.0, frequency=1.3, phase=20.0), KEYS])
def test_scaled_equals_the_original_at_k_t(base):
    k = 2.5
    fast = scaled(base, k)
    times = np.linspace(0, 1.1, 23)
    assert fast.poses(times).allclose(base.poses(k * times))
    np.testing.assert_allclose(fast.angular_speed(times[1:-1]), k * base.angular_speed(k * times[1:-1]), rtol=1e-5, atol=1e-8)
    # Scaling twice composes the factors.
    assert scaled(fast, 0.4).poses(times).allclose(base.poses(times))


def test_scaled_motion_over_scaled_window_matches_remark_2():
    base = ServoOscillation()
    dt = 0.05
    for k in (0.5, 2.0, 4.0):
        fast = scaled(base, k)
        swept_fast = optical_axis_yaw(fast.pose(dt / k)) - optical_axis_yaw(fast.pose(0.0))
        swept_base = optical_axis_yaw(base.pose(dt)) - optical_axis_yaw(base.pose(0.0))
        assert swept_fast == pytest.approx(swept_base, rel=1e-12)


# ---------------------------------------------------------------------------------
# The rig


def test_projector_rides_on_the_rig_at_its_baseline():
    rig = Rig(baseline=(0.05, 0.0, 0.0), projector_rotation=(0.0, -5.0, 0.0), projector_mount="rig")
    servo = ServoOscillation(amplitude=10.0)
    times = np.linspace(0, 1, 11)
    camera, projector = rig.camera_pose(servo, times), rig.projector_pose(servo, times)
    assert camera.allclose(servo.poses(times))
    np.testing.assert_allclose(np.linalg.norm(projector.translation - camera.translation, axis=1), 0.05, atol=1e-12)
    # In the camera's frame the projector stays put, toed in by 5 degrees.
    relative = camera.inverse() @ projector
    np.testing.assert_allclose(relative.translation, np.broadcast_to([0.05, 0, 0], (11, 3)), atol=1e-12)
    np.testing.assert_allclose(np.degrees(optical_axis_yaw(relative)), -5.0, atol=1e-9)


def test_world_mounted_projector_stays_where_it_started():
    rig = Rig(projector_mount="world")
    drone = LinearTranslation(velocity=(0.0, 0.0, 1.0))
    projector = rig.projector_pose(drone, np.array([0.0, 1.0, 2.0]))
    np.testing.assert_allclose(projector.translation, np.broadcast_to([0.05, 0, 0], (3, 3)), atol=1e-12)
    camera = rig.camera_pose(drone, 2.0)
    np.testing.assert_allclose(camera.translation, [0, 0, 2.0])


def test_rotation_angle_inverts_rotation_about():
    angles = np.array([0.0, 0.3, 1.0, 3.0])
    np.testing.assert_allclose(rotation_angle(rotation_about([1, 2, 3], angles)), angles, atol=1e-7)


# ---------------------------------------------------------------------------------
# Motion files


def test_load_motion_builtins_and_overrides():
    assert load_motion("servo") == ServoOscillation()
    assert load_motion("linear") == LinearTranslation()
    assert load_motion("servo", ["motion.amplitude=2.5"]).amplitude == 2.5


def test_load_motion_file_round_trips(tmp_path):
    path = tmp_path / "flight.toml"
    path.write_text(
        '[motion]\nkind = "keyframes"\ntimes = [0, 1, 2]\n'
        "positions = [[0, 0, 0], [0.1, 0, 0.5], [0, 0, 1]]\n"
        "rotations = [[0, 0, 0], [0, 10, 0], [0, 0, 0]]\n"
    )
    traj = load_motion(path)
    assert isinstance(traj, Keyframes)
    np.testing.assert_allclose(traj.pose(1.0).translation, [0.1, 0, 0.5], atol=1e-12)
    rebuilt = Trajectory.from_dict(to_dict(scaled(traj, 3.0)))
    times = np.linspace(0, 0.6, 7)
    assert rebuilt.poses(times).allclose(traj.poses(3 * times))


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('[motion]\nkind = "spin"\n', "motion.kind"),
        ('[motion]\nkind = "servo"\namplitud = 2\n', "motion.amplitud: unknown key"),
        ('[motion]\nkind = "servo"\nfrequency = "fast"\n', "motion.frequency: expected a number"),
        ('[motion]\nkind = "servo"\nfrequency = -1\n', "motion.frequency: must be positive"),
        ('[motion]\nkind = "linear"\nvelocity = [1, 2]\n', "motion.velocity"),
        ('[motoin]\nkind = "servo"\n', "motoin: unknown key"),
        ("[motion\n", "invalid TOML"),
    ],
)
def test_bad_motion_files_are_one_line_errors(tmp_path, text, fragment):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(OptisimError) as info:
        load_motion(path)
    message = str(info.value)
    assert fragment in message and str(path) in message
    assert "\n" not in message


def test_unknown_motion_spec_is_named():
    with pytest.raises(OptisimError, match="'wobble'"):
        load_motion("wobble")
    with pytest.raises(OptisimError, match="no such file"):
        load_motion("missing.toml")


@dataclasses.dataclass(frozen=True)
class Recipe:
    """A config holding a trajectory, as a dataset recipe does."""

    motion: MotionConfig = dataclasses.field(default_factory=ServoOscillation)


def test_motion_config_fields_dispatch_on_kind():
    recipe = from_dict(Recipe, {"motion": {"kind": "linear", "velocity": [0, 0, 1]}})
    assert recipe.motion == LinearTranslation(velocity=(0.0, 0.0, 1.0))
    with pytest.raises(ConfigError, match="^motion.velocity"):
        from_dict(Recipe, {"motion": {"kind": "linear", "velocity": [0, 1]}})
