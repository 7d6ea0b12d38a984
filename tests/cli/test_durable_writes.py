"""What is renamed into place reaches the disk before its name does.

A rename can reach the disk before the data it names, so after a power cut a file
replaced without a flush may hold nothing where its old version was. The order of the
flushes (``os.fsync``) and renames (``os.replace``) each writer makes is recorded here, as
a power cut cannot be.
"""

from __future__ import annotations

import errno
import os
from pathlib import Path

import pytest

from optisim.errors import OptisimError
from optisim.io import atomic_dir, atomic_path, staged


@pytest.fixture
def calls(monkeypatch):
    """The flushes and renames made, in order: ("fsync", path) and ("replace", source, target)."""
    made: list[tuple] = []
    fsync, replace = os.fsync, os.replace

    def recording_fsync(fd):
        made.append(("fsync", Path(os.readlink(f"/proc/self/fd/{fd}"))))
        fsync(fd)

    def recording_replace(source, target):
        made.append(("replace", Path(source).resolve(), Path(target).resolve()))
        replace(source, target)

    monkeypatch.setattr(os, "fsync", recording_fsync)
    monkeypatch.setattr(os, "replace", recording_replace)
    return made


def flushed_before(calls: list[tuple], path: Path, index: int) -> bool:
    return ("fsync", path.resolve()) in calls[:index]


def rename_onto(calls: list[tuple], target: Path) -> int:
    return next(i for i, c in enumerate(calls) if c[0] == "replace" and c[2] == target.resolve())


def test_a_file_is_flushed_before_its_rename_and_its_folder_after(tmp_path, calls):
    target = tmp_path / "result.json"
    target.write_text("old")
    with atomic_path(target) as tmp:
        tmp.write_text("new")
        written = tmp.resolve()
    i = rename_onto(calls, target)
    assert calls[i][1] == written
    assert flushed_before(calls, written, i)
    assert ("fsync", tmp_path.resolve()) in calls[i + 1:]
    assert target.read_text() == "new"


def test_every_file_and_folder_of_a_new_folder_is_flushed_before_it_replaces_the_old(tmp_path, calls):
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        (tmp / "frames").mkdir()
        (tmp / "frames" / "0000.exr").write_bytes(b"x" * 100)
        (tmp / "meta.json").write_text("{}")
        written = [p.resolve() for p in (tmp, tmp / "frames", tmp / "frames" / "0000.exr", tmp / "meta.json")]
    i = rename_onto(calls, out)
    assert all(flushed_before(calls, p, i) for p in written)
    assert ("fsync", tmp_path.resolve()) in calls[i + 1:]


def test_a_file_written_inside_a_new_folder_is_flushed_once_with_the_folder(tmp_path, calls):
    # write_exr and write_json go through atomic_path also inside a folder being built
    out = tmp_path / "out"
    with atomic_dir(out) as tmp:
        with atomic_path(tmp / "depth" / "00000.exr") as part:
            part.write_bytes(b"x" * 100)
        written = (tmp / "depth" / "00000.exr").resolve()
    i = rename_onto(calls, out)
    file_flushes = [c for c in calls if c[0] == "fsync" and "00000.exr" in c[1].name]
    assert file_flushes == [("fsync", written)]
    assert flushed_before(calls, written, i)
    assert (out / "depth" / "00000.exr").read_bytes() == b"x" * 100


def test_writing_into_a_new_folder_does_not_list_it_for_each_file(tmp_path, monkeypatch):
    # the sweep for a killed writer's temporaries lists the folder: once per file, a
    # folder of n files would cost n^2 / 2 entries read; a new folder holds no one's
    listed: list[Path] = []
    scandir = os.scandir

    def recording_scandir(path="."):
        listed.append(Path(path).resolve())
        return scandir(path)

    monkeypatch.setattr(os, "scandir", recording_scandir)
    with atomic_dir(tmp_path / "out") as tmp:
        for i in range(20):
            with atomic_path(tmp / f"{i:05d}.exr") as part:
                part.write_bytes(b"x")
        inside = tmp.resolve()
    assert listed.count(inside) == 1  # the swap's flush walks it once
    assert len(list((tmp_path / "out").glob("*.exr"))) == 20
    with atomic_path(tmp_path / "out" / "00000.exr") as part:  # a folder in place is swept as before
        part.write_bytes(b"y")
    assert (tmp_path / "out").resolve() in listed


def test_the_journal_is_on_the_disk_before_the_old_entry_is_set_aside(tmp_path, calls):
    (tmp_path / "mask.svg").write_text("old")
    with staged(tmp_path, ["mask.svg"]) as stage:
        (stage / "mask.svg").write_text("new")
    journal = next(c for c in calls if c[0] == "replace" and c[2].name.startswith(".optisim-swap-"))
    j = calls.index(journal)
    set_aside = next(i for i, c in enumerate(calls) if c[0] == "replace" and c[1] == (tmp_path / "mask.svg").resolve())
    assert flushed_before(calls, journal[1], j)  # the draft's data, then its name
    assert ("fsync", tmp_path.resolve()) in calls[j + 1:set_aside]
    new = rename_onto(calls, tmp_path / "mask.svg")
    assert flushed_before(calls, calls[new][1], set_aside)
    assert (tmp_path / "mask.svg").read_text() == "new"


def test_a_failed_flush_fails_the_write_and_leaves_the_old_file(tmp_path, monkeypatch):
    target = tmp_path / "result.json"
    target.write_text("old")

    def failing(fd):
        raise OSError(errno.EIO, "Input/output error")

    monkeypatch.setattr(os, "fsync", failing)
    with pytest.raises(OSError, match="Input/output"):
        with atomic_path(target) as tmp:
            tmp.write_text("new")
    with pytest.raises(OSError):
        with atomic_dir(tmp_path / "out") as tmp:
            (tmp / "a").write_text("new")
    assert target.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["result.json"]


def test_a_file_system_that_cannot_flush_is_written_as_it_allows(tmp_path, monkeypatch):
    def unsupported(fd):
        raise OSError(errno.EINVAL, "Invalid argument")

    monkeypatch.setattr(os, "fsync", unsupported)
    with atomic_path(tmp_path / "result.json") as tmp:
        tmp.write_text("new")
    assert (tmp_path / "result.json").read_text() == "new"
    with pytest.raises(OptisimError):  # the writers' own checks still apply
        with atomic_path(tmp_path) as tmp:
            pass


def test_a_pipe_or_a_link_in_a_new_folder_is_not_opened(tmp_path, calls):
    # opening a pipe to flush it would wait for a writer that never comes
    with atomic_dir(tmp_path / "out") as tmp:
        os.mkfifo(tmp / "pipe")
        (tmp / "data").write_text("x")
        os.symlink(tmp / "data", tmp / "link")
    flushed = {c[1].name for c in calls if c[0] == "fsync"}
    assert "data" in flushed and not {"pipe", "link"} & flushed
    assert (tmp_path / "out" / "pipe").exists()
