"""A run killed outright (SIGKILL: no handler runs) in the renames that put a result in
place never loses the old result: the next command that writes there completes the swap
or undoes it, and leaves nothing hidden behind.

Each writer is run in a child that kills itself before its k-th file operation of the
swap (every rename, unlink and removal, the journal's own write included), for every k
until the child gets through."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from optisim.io import (MARKER, atomic_dir, atomic_paths, check_output_file, check_output_folder,
                        check_resumable_folder, mark_output_folder, staged)

REPO = Path(__file__).resolve().parents[2]

CHILD = r"""
import os, shutil, signal, sys
from pathlib import Path
import optisim.io as io

scenario, folder, kill_at = sys.argv[1], Path(sys.argv[2]), int(sys.argv[3])
steps = 0

def counted(operation):
    def step(*args, **kwargs):
        global steps
        steps += 1
        if steps == kill_at:
            os.kill(os.getpid(), signal.SIGKILL)
        return operation(*args, **kwargs)
    return step

swap = io._swap_together
def swap_counted(moves):
    os.replace, os.unlink, shutil.rmtree = counted(os.replace), counted(os.unlink), counted(shutil.rmtree)
    Path.write_text = counted(Path.write_text)
    swap(moves)
io._swap_together = swap_counted

if scenario == "folder":
    with io.atomic_dir(folder / "out") as tmp:
        (tmp / "a.txt").write_text("new a")
        (tmp / "b.txt").write_text("new b")
elif scenario == "pair":
    with io.atomic_paths(folder / "frame.exr", folder / "frame_depth.exr") as (image, depth):
        image.write_text("new image")
        depth.write_text("new depth")
else:
    with io.staged(folder / "out", ["a.txt", "b.txt", "parts"]) as stage:
        (stage / "a.txt").write_text("new a")
        (stage / "b.txt").write_text("new b")
"""


def _tree(folder: Path) -> dict[str, str]:
    """Every file under ``folder`` a reader sees (markers too, no hidden temporary) and its text."""
    def seen(p: Path) -> bool:
        return p.is_file() and all(not part.startswith(".") or part == MARKER for part in p.relative_to(folder).parts)

    return {str(p.relative_to(folder)): p.read_text() for p in sorted(folder.rglob("*")) if seen(p)}


def _prepare(scenario: str, folder: Path) -> tuple[dict, dict]:
    """The old result in ``folder``, and the trees before and after a swap that completes."""
    if scenario == "pair":
        (folder / "frame.exr").write_text("old image")
        (folder / "frame_depth.exr").write_text("old depth")
        return _tree(folder), {"frame.exr": "new image", "frame_depth.exr": "new depth"}
    out = mark_output_folder(folder / "out")
    marker = (out / MARKER).read_text()
    (out / "a.txt").write_text("old a")
    if scenario == "folder":
        (out / "old.txt").write_text("only in the old result")
        return _tree(folder), {f"out/{MARKER}": marker, "out/a.txt": "new a", "out/b.txt": "new b"}
    mark_output_folder(out / "parts")  # ours and not written again: it goes with the swap
    (out / "parts" / "p.txt").write_text("old part")
    (out / "other.txt").write_text("other work")  # not named: always kept
    return _tree(folder), {f"out/{MARKER}": marker, "out/a.txt": "new a", "out/b.txt": "new b",
                           "out/other.txt": "other work"}


def _next_command_checks(scenario: str, folder: Path) -> None:
    """What a verb does first: check its output, which settles a killed swap there."""
    if scenario == "pair":
        check_output_file(folder / "frame.exr", overwrite=True)
    elif scenario == "folder":
        check_output_folder(folder / "out", overwrite=True)
    else:
        check_resumable_folder(folder / "out")


def _next_command_writes(scenario: str, folder: Path) -> None:
    if scenario == "pair":
        with atomic_paths(folder / "frame.exr", folder / "frame_depth.exr") as (image, depth):
            image.write_text("third image")
            depth.write_text("third depth")
    elif scenario == "folder":
        with atomic_dir(folder / "out") as tmp:
            (tmp / "a.txt").write_text("third a")
    else:
        with staged(folder / "out", ["a.txt"]) as stage:
            (stage / "a.txt").write_text("third a")


@pytest.mark.parametrize("scenario", ["folder", "pair", "stage"])
def test_a_run_killed_at_any_step_of_its_swap_loses_nothing(tmp_path, scenario):
    outcomes = []
    for kill_at in range(1, 40):
        folder = tmp_path / f"k{kill_at}"
        folder.mkdir()
        before, after = _prepare(scenario, folder)
        child = subprocess.run([sys.executable, "-c", CHILD, scenario, str(folder), str(kill_at)],
                               env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                               timeout=60)
        _next_command_checks(scenario, folder)
        settled = _tree(folder)
        assert settled in (before, after), (kill_at, child.stderr, settled)
        outcomes.append("old" if settled == before else "new")
        _next_command_writes(scenario, folder)
        hidden = [str(p.relative_to(folder)) for p in folder.rglob(".*") if p.name != MARKER]
        assert hidden == [], (kill_at, hidden)
        if child.returncode == 0:
            break
        assert child.returncode == -9, child.stderr
    else:
        pytest.fail("the child never got through its swap")
    # killed in the first renames the old result stays; after the last one the new one does
    assert outcomes[0] == "old" and outcomes[-1] == "new" and len(outcomes) >= 5, outcomes
    assert outcomes == sorted(outcomes, key=("old", "new").index), outcomes  # once new, never back


def test_a_live_writers_or_another_hosts_journal_is_left_alone(tmp_path):
    out = mark_output_folder(tmp_path / "out")
    (out / ".a.txt.old-1-0000aaaa").write_text("set aside")
    moves = {"moves": [[".staged.tmp-1-0000bbbb/a.txt", "a.txt", ".a.txt.old-1-0000aaaa"]]}
    live = out / f".optisim-swap-{socket.gethostname()}-{os.getpid()}-0000cccc.json"
    other = out / f".optisim-swap-another-host-{os.getpid() + 1}-0000dddd.json"
    for journal in (live, other):
        journal.write_text(json.dumps(moves))
    with staged(out, ["b.txt"]) as stage:
        (stage / "b.txt").write_text("new b")
    assert live.is_file() and other.is_file() and (out / ".a.txt.old-1-0000aaaa").read_text() == "set aside"
    assert not (out / "a.txt").exists() and (out / "b.txt").read_text() == "new b"


def test_a_file_made_since_where_a_killed_swap_left_a_gap_is_kept(tmp_path):
    """Killed with an old file set aside and the new one not yet in place: a file someone
    writes there before the next command is theirs, and settling the swap leaves it."""
    gaps = 0
    for kill_at in range(1, 40):
        folder = tmp_path / f"k{kill_at}"
        folder.mkdir()
        _prepare("pair", folder)
        child = subprocess.run([sys.executable, "-c", CHILD, "pair", str(folder), str(kill_at)],
                               env={**os.environ, "PYTHONPATH": str(REPO)}, capture_output=True, text=True,
                               timeout=60)
        if child.returncode == 0:
            break
        if not (folder / "frame.exr").exists():
            gaps += 1
            (folder / "frame.exr").write_text("the user's")
            check_output_file(folder / "frame.exr", overwrite=True)
            assert (folder / "frame.exr").read_text() == "the user's", kill_at
    assert gaps >= 1
