"""``events`` and ``event-frames`` on bad input: one line, exit 2, nothing written; and the
sensor size of files that do not record it."""

from __future__ import annotations

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc filter for h5py)
import numpy as np
import pytest

from optisim.events import Events
from optisim.events.dsec import write_events

from refusal import assert_refused  # noqa: F401  (fixture)


def npz(path, t, frames=None):
    frames = np.ones((len(t), 8, 8), np.float32) if frames is None else frames
    np.savez(path, frames=frames, t=np.asarray(t))
    return path


def foreign_event_file(path, xs, ys, width=None, height=None):
    """A DSEC file as another tool writes it: without the width/height attributes."""
    n = len(xs)
    events = Events(np.asarray(xs, np.uint16), np.asarray(ys, np.uint16), np.arange(n, dtype=np.int64) * 100,
                    np.ones(n, np.uint8))
    write_events(path, events, height or max(ys) + 1, width or max(xs) + 1, t_offset_us=0)
    with h5py.File(path, "r+") as f:
        for key in ("width", "height"):
            del f.attrs[key]
    return path


@pytest.mark.parametrize("times, fragments", [
    (np.arange(5) * 1_000_000, ("t must be seconds", "nanoseconds")),  # 1 ms frames in nanoseconds
    (np.linspace(0, 5000, 5), ("t spans 5000 s", "at most 4295 s")),
    (np.linspace(0, 1000, 5000), ("1000 s", "--allow-large")),
])
def test_events_refuses_times_before_emulating(assert_refused, tmp_path, times, fragments):
    source = npz(tmp_path / "frames.npz", times)
    assert_refused("events", source, "--out", tmp_path / "ev.h5", fragments=(str(source), *fragments))


def test_events_refuses_object_arrays_without_suggesting_pickle(assert_refused, tmp_path):
    source = tmp_path / "obj.npz"
    np.savez(source, frames=np.array([1, "a"], dtype=object), t=np.array([0.0, 1e-3]))
    line = assert_refused("events", source, "--out", tmp_path / "ev.h5", fragments=(str(source), "numeric arrays"))
    assert "pickle" not in line


@pytest.mark.parametrize("args", [["--seed", "-1"], ["--seed", "4294967296"], ["--set", "nonsense=1"]])
def test_events_refuses_options(assert_refused, tmp_path, args):
    source = npz(tmp_path / "frames.npz", np.arange(3) * 1e-3)
    assert_refused("events", source, "--out", tmp_path / "ev.h5", *args, fragments=(args[0],))


@pytest.mark.parametrize("args, fragments", [
    (["--bins", "1000000", "--representation", "voxel"], ("--bins", "less than 1025")),
    (["--window", "0"], ("--window",)),
    (["--window", "inf"], ("--window", "finite")),
    (["--width", "0", "--height", "4"], ("--width",)),
])
def test_event_frames_refuses_options(assert_refused, tmp_path, args, fragments):
    source = foreign_event_file(tmp_path / "ev.h5", [1, 2], [1, 2], 4, 4)
    assert_refused("event-frames", source, "--out", tmp_path / "frames", *args, fragments=fragments)


def test_event_frames_refuses_a_huge_stack(assert_refused, tmp_path):
    source = foreign_event_file(tmp_path / "ev.h5", [1, 2], [1, 2])
    with h5py.File(source, "r+") as f:
        f.attrs["t_end"] = 10**9  # 1000 s of recording: 1e6 windows of 1 ms
    assert_refused("event-frames", source, "--window", "0.001", "--out", tmp_path / "frames",
            fragments=("event frames", "--allow-large"))


def test_a_stray_event_does_not_make_a_huge_sensor(assert_refused, cli, tmp_path):
    source = foreign_event_file(tmp_path / "ev.h5", [3, 5, 60000], [2, 4, 1])
    assert_refused("event-frames", source, "--out", tmp_path / "frames", fragments=("--width and --height", "60001"))
    assert_refused("event-frames", source, "--width", "64", "--height", "48", "--out", tmp_path / "frames",
            fragments=("x = 60000", "outside that sensor"))


def test_width_and_height_set_the_sensor_of_a_foreign_file(cli, tmp_path):
    source = foreign_event_file(tmp_path / "ev.h5", [3, 5], [2, 4])
    result = cli("event-frames", source, "--width", "64", "--height", "48", "--out", tmp_path / "frames")
    assert result.code == 0, result.err
    stack = np.load(tmp_path / "frames" / "event_frames.npy")
    assert stack.shape[2:] == (48, 64)
    assert stack[0, 0, 2, 3] == 1 and stack[0, 0, 4, 5] == 1 and stack.sum() == 2


def test_a_small_guess_is_used_and_said(cli, tmp_path):
    source = foreign_event_file(tmp_path / "ev.h5", [3, 5], [2, 4])
    result = cli("event-frames", source, "--out", tmp_path / "frames")
    assert result.code == 0, result.err
    assert "no sensor size recorded" in result.err and "6 x 5" in result.err
    assert np.load(tmp_path / "frames" / "event_frames.npy").shape[2:] == (5, 6)


@pytest.mark.parametrize("args, fragment", [
    (["convert", "in.h5", "out.raw", "--start", "nan"], "--start"),
    (["convert", "in.h5", "out.raw", "--end", "inf"], "--end"),
    (["infer", "in.h5", "--model", "run", "--out", "o", "--window", "inf"], "--window"),
    (["infer", "in.h5", "--model", "run", "--out", "o", "--window", "0"], "--window"),
    (["infer", "in.h5", "--model", "run", "--out", "o", "--start", "-1"], "--start"),
])
def test_convert_and_infer_times_must_be_finite_and_in_range(assert_refused, args, fragment):
    assert_refused(*args, fragments=(fragment,))
