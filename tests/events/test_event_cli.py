"""``optisim events`` and ``optisim event-frames`` end to end, and their bad inputs."""

from __future__ import annotations

import csv
import json

import h5py
import hdf5plugin  # noqa: F401  (registers the Blosc filter for h5py)
import numpy as np
import pytest
from conftest import assert_one_line_error

from optisim.events import EmulatorConfig, EventEmulator, Events, read_events
from optisim.io import write_exr

H, W, T = 18, 24, 21


def sequence(seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Dots sliding on black, 1 ms apart: (frames, t)."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:H, 0:W]
    cy, cx = rng.uniform(0, H, 5), rng.uniform(0, W, 5)
    frames = np.zeros((T, H, W), np.float32)
    for i in range(T):
        for y, x in zip(cy, cx + 0.4 * i):
            frames[i] = np.maximum(frames[i], np.clip(3.5 - np.hypot(xx - x, yy - y), 0, 1))
    return frames, 0.25 + np.arange(T) * 1e-3


def save_npz(path, frames, t):
    np.savez(path, frames=frames, t=t)
    return path


def save_exr_folder(folder, frames, t):
    folder.mkdir()
    rows = [["file", "t_s"]]
    for i, (frame, ti) in enumerate(zip(frames, t)):
        write_exr(folder / f"frame_{i:04d}.exr", frame)
        rows.append([f"frame_{i:04d}.exr", repr(float(ti))])
    with (folder / "timestamps.csv").open("w", newline="") as fh:
        csv.writer(fh).writerows(rows)
    return folder


def test_events_from_npz_writes_a_dsec_file_of_the_emulated_stream(cli, tmp_path):
    frames, t = sequence()
    out = tmp_path / "events.h5"
    result = cli("events", save_npz(tmp_path / "seq.npz", frames, t), "--out", out, "--preset", "clean",
                 "--set", "threshold_on=0.25", "--seed", "3")
    assert result.code == 0, result.err
    # The file holds what the emulator gives for those frames and that config.
    cfg = EmulatorConfig.preset("clean", threshold_on=0.25)
    emu = EventEmulator(cfg, H, W, seed=3)
    emu.reset(frames[0], t[0])
    expected = Events.concatenate([emu.feed(f, ti) for f, ti in zip(frames[1:], t[1:])])
    got = read_events(out)
    assert len(expected) > 100
    for field in "xytp":
        assert np.array_equal(getattr(got, field), getattr(expected, field))
    with h5py.File(out, "r") as f:
        assert f["t_offset"][()] == 250_000
        assert json.loads(f.attrs["emulator_config"])["threshold_on"] == 0.25
        assert f.attrs["width"] == W and f.attrs["height"] == H and f.attrs["seed"] == 3
        assert f.attrs["t_end"] == 250_000 + (T - 1) * 1000
    assert f"{len(expected)} events" in result.out


def test_exr_folder_gives_the_same_events_as_the_npz(cli, tmp_path):
    frames, t = sequence(1)
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    assert cli("events", save_npz(tmp_path / "s.npz", frames, t), "--out", a).code == 0
    result = cli("events", save_exr_folder(tmp_path / "exr", frames, t), "--out", b)
    assert result.code == 0, result.err
    ea, eb = read_events(a), read_events(b)
    assert len(ea) > 0 and all(np.array_equal(getattr(ea, f), getattr(eb, f)) for f in "xytp")


@pytest.mark.parametrize("representation, channels", [("count", 1), ("polarity", 2), ("voxel", 3)])
def test_event_frames_cover_the_recording_window_by_window(cli, tmp_path, representation, channels):
    frames, t = sequence(2)
    ev_path = tmp_path / "e.h5"
    assert cli("events", save_npz(tmp_path / "s.npz", frames, t), "--out", ev_path, "--preset", "clean").code == 0
    out = tmp_path / "frames"
    result = cli("event-frames", ev_path, "--window", "0.005", "--representation", representation,
                 "--bins", "3", "--out", out)
    assert result.code == 0, result.err
    stack = np.load(out / "event_frames.npy")
    assert stack.shape == (4, channels, H, W) and stack.dtype == np.float32  # 20 ms in 5 ms windows
    with (out / "windows.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    events = read_events(ev_path)
    assert sum(int(r["events"]) for r in rows) == len(events)
    if representation == "count":
        assert stack.sum() == len(events)
    elif representation == "polarity":
        assert stack[:, 0].sum() == events.p.sum()
    else:
        assert np.isclose(stack.sum(), 2.0 * events.p.sum() - len(events), atol=1e-2)
    assert sorted(p.name for p in (out / "previews").iterdir()) == [f"{i:05d}.png" for i in range(4)]
    assert (out / "previews" / "00000.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def no_output(tmp_path, name) -> bool:
    return not any(p.name.startswith(name) or p.name.startswith("." + name) for p in tmp_path.iterdir())


@pytest.mark.parametrize(
    "mutate, fragment",
    [
        (lambda f, t: (np.where(np.arange(f.size).reshape(f.shape) == 999, np.nan, f), t), "NaN"),
        (lambda f, t: (f - 0.5, t), "non-negative"),
        (lambda f, t: (f, t[::-1]), "timestamps must increase"),
        (lambda f, t: (f, np.concatenate([t[:5], t[4:-1]])), "timestamps must increase"),
        (lambda f, t: (f, t[:-1]), "t has shape"),
        (lambda f, t: (f[0], t), "frames must be (T, H, W)"),
    ],
)
def test_bad_npz_inputs_are_one_line_errors_and_leave_no_file(cli, tmp_path, mutate, fragment):
    frames, t = mutate(*sequence())
    result = cli("events", save_npz(tmp_path / "bad.npz", frames, t), "--out", tmp_path / "out.h5")
    assert_one_line_error(result, fragment)
    assert no_output(tmp_path, "out.h5")


def test_bad_exr_folders_are_one_line_errors(cli, tmp_path):
    frames, t = sequence()
    folder = save_exr_folder(tmp_path / "exr", frames[:4], t[:4])
    write_exr(folder / "frame_0002.exr", np.zeros((H + 1, W), np.float32))  # a frame of another size
    assert_one_line_error(cli("events", folder, "--out", tmp_path / "o.h5"), "frame_0002.exr", "shape")
    assert no_output(tmp_path, "o.h5")
    (folder / "frame_0002.exr").unlink()
    assert_one_line_error(cli("events", folder, "--out", tmp_path / "o.h5"), "not found")
    (folder / "timestamps.csv").write_text("name,time\nframe_0000.exr,0\n")
    assert_one_line_error(cli("events", folder, "--out", tmp_path / "o.h5"), "header must be 'file,t_s'")
    (folder / "timestamps.csv").unlink()
    assert_one_line_error(cli("events", folder, "--out", tmp_path / "o.h5"), "timestamps.csv")
    assert no_output(tmp_path, "o.h5")


def test_unreadable_inputs_and_bad_settings_are_one_line_errors(cli, tmp_path):
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    assert_one_line_error(cli("events", junk, "--out", tmp_path / "o.h5"), "not a readable .npz")
    assert_one_line_error(cli("events", tmp_path / "missing.npz", "--out", tmp_path / "o.h5"), "no such file")
    frames, t = sequence()
    seq = save_npz(tmp_path / "s.npz", frames, t)
    assert_one_line_error(cli("events", seq, "--out", tmp_path / "o.h5", "--set", "threshold_of=0.3"),
                          "threshold_of", "unknown key")
    assert_one_line_error(cli("events", seq, "--out", tmp_path / "o.h5", "--preset", "dirty"), "preset")
    assert_one_line_error(cli("events", seq, "--out", tmp_path / "o.h5", "--set", "refractory_period=-1"),
                          "refractory_period")
    assert no_output(tmp_path, "o.h5")
    bad_h5 = tmp_path / "bad.h5"
    bad_h5.write_bytes(b"\x89HDF\r\n\x1a\n garbage")
    assert_one_line_error(cli("event-frames", bad_h5, "--out", tmp_path / "f"), "not a readable HDF5")
    assert_one_line_error(cli("event-frames", bad_h5, "--window", "0", "--out", tmp_path / "f"), "--window")
    assert no_output(tmp_path, "f")
