"""Every verb that writes a folder or a file: never replaces what it did not write.

A folder verb refuses a non-empty ``--out`` without optisim's marker (``--overwrite``
does not change that), refuses its own earlier output unless ``--overwrite``, and
leaves nothing behind when it fails or is killed.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from optisim.errors import OptisimError
from optisim.io import MARKER, atomic_dir, atomic_path, atomic_paths, check_output_folder, mark_output_folder, staged

from refusal import assert_refused, user_folder  # noqa: F401  (fixtures)

REPO = Path(__file__).resolve().parents[2]

FOLDER_VERBS = {
    "psf-bank": ["psf-bank", "--renderer", "wave", "--depths", "0.5"],
    "render-sequence": ["render-sequence", "wall"],
    "event-frames": ["event-frames", "missing.h5"],
    "plot": ["plot", "blur-sensitivity"],
    "aperture show": ["aperture", "show"],
    "eval": ["eval", "no-run", "--data", "no-data"],
    "train": ["train", "quick", "--data", "no-data"],
    "infer": ["infer", "missing.h5", "--model", "no-run"],
    "demo": ["demo", "--tiny"],
    "bench apertures": ["bench", "apertures", "--tiny", "--apertures", "w", "--focus", "0.5"],
    "design aperture": ["design", "aperture", "--tiny", "--no-bench"],
}

# verbs that resume into their own folder (a cache of finished work) have no --overwrite
RESUMING = {"train", "demo", "bench apertures", "design aperture"}


@pytest.mark.parametrize("verb, overwrite", [(v, o) for v in FOLDER_VERBS for o in (False, True)
                                             if not (v in RESUMING and o)])
def test_a_folder_of_the_users_is_never_replaced(assert_refused, user_folder, verb, overwrite):
    args = [*FOLDER_VERBS[verb], "--out", user_folder] + (["--overwrite"] if overwrite else [])
    line = assert_refused(*args, fragments=(str(user_folder), "not written by optisim"))
    assert "--overwrite" in line or verb in RESUMING
    assert (user_folder / "notes.txt").read_text() == "my notes\n"


def test_psf_bank_replaces_only_its_own_folder_and_only_with_overwrite(cli, assert_refused, tmp_path):
    out = tmp_path / "bank"
    args = ["psf-bank", "--renderer", "wave", "--depths", "0.5,1", "--size", "65", "--out", out]
    assert cli(*args).code == 0
    assert (out / MARKER).is_file() and (out / "bank.json").is_file()
    (tmp_path / "beside.txt").write_text("keep")
    assert_refused(*args, fragments=(str(out), "--overwrite"))
    first = (out / "psf_1.000m.exr").stat().st_mtime_ns
    assert cli(*args, "--overwrite", "--depths", "0.5,1,2").code == 0
    assert (out / "psf_2.000m.exr").is_file() and (out / "psf_1.000m.exr").stat().st_mtime_ns != first
    assert (tmp_path / "beside.txt").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bank", "beside.txt"]  # no temporary left


def test_an_empty_folder_is_used(cli, tmp_path):
    out = tmp_path / "empty"
    out.mkdir()
    assert cli("plot", "blur-sensitivity", "--out", out).code == 0
    assert (out / "blur_sensitivity.png").is_file() and (out / MARKER).is_file()


def test_a_failure_inside_leaves_the_old_folder_and_no_temporary(tmp_path):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("first")
    with pytest.raises(RuntimeError), atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("second")
        raise RuntimeError("killed")
    assert (out / "a.txt").read_text() == "first"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_a_folder_that_appears_meanwhile_is_not_replaced(tmp_path):
    out = tmp_path / "out"
    with pytest.raises(OptisimError, match="not written by optisim"), atomic_dir(out) as tmp:
        (tmp / "a.txt").write_text("ours")
        out.mkdir()
        (out / "theirs.txt").write_text("theirs")
    assert sorted(p.name for p in out.iterdir()) == ["theirs.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_files_written_together_replace_an_old_pair_whole(tmp_path):
    image, depth = tmp_path / "frame.exr", tmp_path / "frame_depth.exr"
    image.write_text("old image")
    depth.write_text("old depth")
    with atomic_paths(image, depth) as (a, b):
        a.write_text("new image")
        b.write_text("new depth")
    assert (image.read_text(), depth.read_text()) == ("new image", "new depth")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.exr", "frame_depth.exr"]


@pytest.mark.parametrize("old_depth", [True, False])
def test_a_pair_that_cannot_be_written_whole_leaves_the_old_files(tmp_path, old_depth):
    """The second file failing (disk full, Ctrl-C) after the first was written: the old
    pair stays as it was, and no new file stands beside an old partner."""
    image, depth = tmp_path / "frame.exr", tmp_path / "frame_depth.exr"
    image.write_text("old image")
    if old_depth:
        depth.write_text("old depth")
    with pytest.raises(KeyboardInterrupt), atomic_paths(image, depth) as (a, b):
        a.write_text("new image")
        raise KeyboardInterrupt
    assert image.read_text() == "old image"
    assert depth.read_text() == "old depth" if old_depth else not depth.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["frame.exr"] + (["frame_depth.exr"] if old_depth else [])


@pytest.mark.parametrize("old_image", [True, False])
def test_a_failed_swap_puts_the_old_pair_back(tmp_path, monkeypatch, old_image):
    """A rename failing midway (the second file's folder turned read-only): the first
    file, already in place, is taken back (and removed where it had no old one to give
    way to), and the old files restored."""
    image, depth = tmp_path / "frame.exr", tmp_path / "frame_depth.exr"
    if old_image:
        image.write_text("old image")
    depth.write_text("old depth")
    real = os.replace
    def replace(src, dst):
        if Path(dst) == depth and "new" in Path(src).read_text():
            raise PermissionError("read-only")
        return real(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(PermissionError), atomic_paths(image, depth) as (a, b):
        a.write_text("new image")
        b.write_text("new depth")
    assert depth.read_text() == "old depth"
    assert image.read_text() == "old image" if old_image else not image.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == (["frame.exr"] if old_image else []) + ["frame_depth.exr"]


def _tree(folder: Path) -> dict[str, str]:
    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_staged_files_replace_the_old_ones_together_and_leave_the_rest(tmp_path):
    out = mark_output_folder(tmp_path / "out")
    (out / "a.txt").write_text("old a")
    (out / "b.txt").write_text("old b")
    mark_output_folder(out / "parts")
    (out / "parts" / "old.txt").write_text("old part")
    (out / "benchmark.txt").write_text("other work")  # not named: kept
    with staged(out, ["a.txt", "b.txt", "c.txt", "parts"]) as stage:
        (stage / "a.txt").write_text("new a")
        (stage / "c.txt").write_text("new c")  # b.txt not written: a file cannot say whose it is, so it stays
    assert _tree(out) == {MARKER: (out / MARKER).read_text(), "a.txt": "new a", "b.txt": "old b", "c.txt": "new c",
                          "benchmark.txt": "other work"}
    assert not (out / "parts").exists()  # ours, and not written: an earlier run's parts are not this one's


def test_a_stage_stopped_midway_leaves_the_folder_as_it_was(tmp_path):
    out = mark_output_folder(tmp_path / "out")
    (out / "a.txt").write_text("old a")
    mark_output_folder(out / "parts")
    (out / "parts" / "p.txt").write_text("old part")
    before = _tree(out)
    with pytest.raises(KeyboardInterrupt), staged(out, ["a.txt", "b.txt", "parts"]) as stage:
        (stage / "a.txt").write_text("new a")
        (stage / "b.txt").write_text("new b")
        raise KeyboardInterrupt
    assert _tree(out) == before
    assert sorted(p.name for p in out.iterdir()) == sorted([MARKER, "a.txt", "parts"])


def test_a_failed_staged_swap_puts_everything_back(tmp_path, monkeypatch):
    out = mark_output_folder(tmp_path / "out")
    (out / "a.txt").write_text("old a")
    (out / "b.txt").write_text("old b")
    before = _tree(out)
    real = os.replace
    def replace(src, dst):
        if Path(dst) == out / "b.txt" and Path(src).is_file() and Path(src).read_text() == "new b":
            raise PermissionError("read-only")
        return real(src, dst)
    monkeypatch.setattr(os, "replace", replace)
    with pytest.raises(PermissionError), staged(out, ["a.txt", "b.txt"]) as stage:
        (stage / "a.txt").write_text("new a")
        (stage / "b.txt").write_text("new b")
    assert _tree(out) == before and sorted(p.name for p in out.iterdir()) == [MARKER, "a.txt", "b.txt"]


def test_a_journal_that_cannot_be_written_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    """The swap's journal is written before the first rename: a disk full there moves nothing
    and leaves no draft behind."""
    out = mark_output_folder(tmp_path / "out")
    (out / "a.txt").write_text("old a")
    before = _tree(out)
    real = Path.write_text
    def write_text(self, *args, **kwargs):
        if self.name.startswith(".optisim-swap-"):
            real(self, "{\"mo")
            raise OSError(28, "No space left on device")
        return real(self, *args, **kwargs)
    monkeypatch.setattr(Path, "write_text", write_text)
    with pytest.raises(OSError, match="No space"), staged(out, ["a.txt"]) as stage:
        (stage / "a.txt").write_text("new a")
    assert _tree(out) == before and sorted(p.name for p in out.iterdir()) == [MARKER, "a.txt"]


def test_a_stage_never_removes_a_folder_of_the_users(tmp_path):
    out = mark_output_folder(tmp_path / "out")
    (out / "parts").mkdir()
    (out / "parts" / "mine.txt").write_text("the user's")
    (out / "notes.txt").write_text("the user's notes")
    with staged(out, ["a.txt", "parts", "notes.txt"]) as stage:  # not written: the user's folder and file stay
        (stage / "a.txt").write_text("new a")
    assert (out / "parts" / "mine.txt").read_text() == "the user's"
    assert (out / "notes.txt").read_text() == "the user's notes"
    with pytest.raises(OptisimError, match="not written by optisim"), staged(out, ["parts"]) as stage:
        mark_output_folder(stage / "parts")
    assert (out / "parts" / "mine.txt").read_text() == "the user's" and not list(out.glob(".*tmp*"))


@pytest.mark.parametrize("args, existing", [
    (["render", "wall", "--out", "{d}/frame.exr"], "frame.exr"),
    (["render", "wall", "--out", "{d}/frame.exr"], "frame_depth.exr"),
    (["events", "x.npz", "--out", "{d}/ev.h5"], "ev.h5"),
    (["aperture", "export", "w", "--out", "{d}/w.stl"], "w.stl"),
    (["dataset", "show", "no-data", "--out", "{d}/grid.png"], "grid.png"),
    (["export", "no-run", "--onnx", "{d}/net.onnx"], "net.onnx"),
    (["convert", "{d}/in.h5", "{d}/out.raw"], "out.raw"),
])
def test_a_file_is_not_clobbered_without_overwrite(assert_refused, tmp_path, args, existing):
    (tmp_path / existing).write_bytes(b"the user's bytes")
    assert_refused(*[a.format(d=tmp_path) for a in args], fragments=(existing, "--overwrite"))


def test_output_under_a_pseudo_filesystem_is_one_line(assert_refused):
    assert_refused("psf-bank", "--renderer", "wave", "--depths", "0.5", "--out", "/proc/optisim-out/bank",
            fragments=("/proc",))
    assert_refused("plot", "blur-sensitivity", "--out", "/proc/self/optisim-out", fragments=("/proc/self",))


def test_check_output_folder_accepts_absent_empty_and_marked(tmp_path):
    assert check_output_folder(tmp_path / "absent") == tmp_path / "absent"
    (tmp_path / "marked").mkdir()
    (tmp_path / "marked" / MARKER).write_text("{}")
    with pytest.raises(OptisimError, match="--overwrite"):
        check_output_folder(tmp_path / "marked")
    check_output_folder(tmp_path / "marked", overwrite=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(OptisimError, match="not a directory"):
        check_output_folder(tmp_path / "file", overwrite=True)


def default_signals() -> None:
    """In the child: the default action for the stop signals, whatever the test runner
    inherited (a runner started by ``nohup`` or in the background ignores some)."""
    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_DFL)


def ignore_hangup() -> None:
    """In the child: SIGHUP ignored, as ``nohup`` leaves it."""
    default_signals()
    signal.signal(signal.SIGHUP, signal.SIG_IGN)


def signalled_bank_run(tmp_path, depths: str, size: int, preexec, sig, *, after: float, timeout: float):
    """A ``psf-bank`` run into ``tmp_path/bank`` sent ``sig`` ``after`` seconds into
    writing; returns (exit status, stderr)."""
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen([sys.executable, "-m", "optisim.cli", "psf-bank", "--renderer", "wave",
                             "--depths", depths, "--size", str(size), "--out", str(tmp_path / "bank")],
                            cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=preexec)
    try:
        deadline = time.monotonic() + 60
        while not any(p.name.startswith(".bank.tmp-") for p in tmp_path.iterdir()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < deadline, "the run never started writing"
            time.sleep(0.05)
        time.sleep(after)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=timeout)
    finally:
        proc.kill()
    return proc.returncode, err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGHUP])
def test_a_killed_run_removes_its_temporary_folder(tmp_path, sig):
    code, err = signalled_bank_run(tmp_path, "0.3:2.5:0.0025", 129, default_signals, sig, after=0.3, timeout=60)
    assert code == 128 + sig, err
    assert "partial output removed" in err.splitlines()[-1] and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []



def test_the_next_run_clears_what_a_run_killed_outright_left(tmp_path):
    # SIGKILL runs no handler: the hidden folder stays until a run into the same place clears it
    code, _ = signalled_bank_run(tmp_path, "0.3:2.5:0.0025", 129, default_signals, signal.SIGKILL, after=0.3,
                                 timeout=60)
    assert code == -signal.SIGKILL
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".bank.tmp-")
    again = subprocess.run([sys.executable, "-m", "optisim.cli", "psf-bank", "--renderer", "wave", "--depths",
                            "0.5:1.5:0.5", "--size", "33", "--out", str(tmp_path / "bank")], cwd=tmp_path,
                           env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0, again.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["bank"]


def test_only_a_dead_writers_stage_of_this_host_is_cleared(tmp_path):
    import json
    import socket

    out = mark_output_folder(tmp_path / "out")
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True)
    dead = int(gone.stdout)

    def stage(pid: int, host: str | None, tag: str) -> Path:
        folder = out / f".staged.tmp-{pid}-{tag}"
        folder.mkdir()
        (folder / "mask.svg").write_text("half written")
        if host is not None:
            (folder / MARKER).write_text(json.dumps({"host": host}))
        return folder

    stale = stage(dead, socket.gethostname(), "0000aaaa")
    kept = [stage(os.getpid(), socket.gethostname(), "0000bbbb"),  # a live writer's
            stage(dead, "another-host", "0000cccc"),  # a shared disk: its pid says nothing here
            stage(dead, None, "0000dddd")]  # no marker: not known to be optisim's
    (out / f".staged.tmp-{dead}-0000eeee").write_text("a file")  # files carry no marker
    with staged(out, ["a.txt"]) as new:
        (new / "a.txt").write_text("new a")
    assert not stale.exists() and all(k.is_dir() for k in kept)
    assert (out / f".staged.tmp-{dead}-0000eeee").is_file() and (out / "a.txt").read_text() == "new a"

def test_the_next_write_of_a_file_clears_the_temporary_a_writer_killed_outright_left(tmp_path):
    import hashlib
    import socket

    target = tmp_path / "result.json"
    target.write_text("old")
    child = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from optisim.io import atomic_path\n"
        "with atomic_path(sys.argv[1]) as tmp:\n"
        "    tmp.write_text('half'); print(tmp.name, flush=True); time.sleep(120)\n"), str(target)],
        env={**os.environ, "PYTHONPATH": str(REPO)}, stdout=subprocess.PIPE, text=True)
    try:
        left = tmp_path / child.stdout.readline().strip()
    finally:
        child.kill()
        child.wait()
    assert left.read_text() == "half" and target.read_text() == "old"
    tag = hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]
    other = "0" * 8 if tag != "0" * 8 else "1" * 8
    kept = [tmp_path / f".result.json.tmp-{os.getpid()}-0000aaaa-{tag}",  # a live writer's
            tmp_path / f".result.json.tmp-{child.pid}-0000bbbb-{other}",  # another host's (a shared disk)
            tmp_path / f".result.json.tmp-{child.pid}-0000cccc",  # no host in its name
            tmp_path / f".notes.tmp-{child.pid}-0000dddd-{tag}"]  # another target's
    for path in kept:
        path.write_text("kept")
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert not left.exists() and target.read_text() == "new"
    assert all(path.read_text() == "kept" for path in kept)


def test_a_run_under_nohup_outlives_a_hangup(tmp_path):
    code, err = signalled_bank_run(tmp_path, "0.3:2.5:0.02", 65, ignore_hangup, signal.SIGHUP, after=0.0, timeout=120)
    assert code == 0, err
    out = tmp_path / "bank"
    assert len(list(out.glob("psf_*.exr"))) == 111 and (out / "bank.json").is_file()


def test_event_frames_refuses_the_working_directory(assert_refused, tmp_path, monkeypatch):
    (tmp_path / "keep.txt").write_text("keep")
    monkeypatch.chdir(tmp_path)
    assert_refused("event-frames", "x.h5", "--out", ".", fragments=("not written by optisim",))
    assert np.array_equal(sorted(p.name for p in tmp_path.iterdir()), ["keep.txt"])


def test_a_run_stopped_before_its_first_epoch_is_trains_own(assert_refused, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "run.json").write_text("{}")  # what train leaves before its first checkpoint
    line = assert_refused("train", "quick", "--data", tmp_path / "none", "--out", run, fragments=("no such dataset",))
    assert "not written by optisim" not in line


def test_a_refused_command_leaves_no_empty_folders(assert_refused, tmp_path):
    assert_refused("psf-bank", "--depths", "0.3:2.5:0.0000001", "--out", tmp_path / "a" / "b" / "bank",
            fragments=("--allow-large",))
    assert_refused("render", "wall", "--seed", "7", "--spp", "0", "--out", tmp_path / "c" / "f.exr",
                   fragments=("--spp",))
    assert list(tmp_path.iterdir()) == []
