"""Two runs never write one folder at once: the second is refused with one line naming the
first, or (a benchmark's configuration) waits for it; a lock never outlives its run."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from optisim.errors import OptisimError
from optisim.io import held

from refusal import assert_refused  # noqa: F401  (fixture)

REPO = Path(__file__).resolve().parents[2]

HOLDER = r"""
import sys, time
from optisim.io import held
with held(sys.argv[1]):
    print("holding", flush=True)
    time.sleep(float(sys.argv[2]))
"""


def holder(folder: Path, seconds: float) -> subprocess.Popen:
    """Another process holding ``folder`` for ``seconds``, once it says so."""
    proc = subprocess.Popen([sys.executable, "-c", HOLDER, str(folder), str(seconds)], stdout=subprocess.PIPE,
                            text=True, env={**os.environ, "PYTHONPATH": str(REPO)})
    assert proc.stdout.readline().strip() == "holding"
    return proc


def test_a_held_folder_is_refused_naming_its_run_and_freed_when_that_run_is_killed(tmp_path):
    folder = tmp_path / "out"
    proc = holder(folder, 60)
    try:
        with pytest.raises(OptisimError, match=rf"another optisim run \(pid {proc.pid} on .+\).*another --out"):
            with held(folder):
                pass
        proc.send_signal(signal.SIGKILL)  # no handler runs: the system releases the lock
        proc.wait(timeout=30)
        with held(folder):
            assert (tmp_path / ".out.optisim-lock").is_file()
    finally:
        proc.kill()
    assert list(tmp_path.iterdir()) == []  # released: the lock file goes with it


def test_a_file_at_the_locks_name_that_optisim_did_not_write_is_left_as_it_was(tmp_path):
    folder = tmp_path / "out"
    theirs = tmp_path / ".out.optisim-lock"
    theirs.write_text("notes of my own\n")
    with pytest.raises(OptisimError, match="is not an optisim lock"):
        with held(folder):
            pass
    assert theirs.read_text() == "notes of my own\n"
    theirs.write_text('{"host": "elsewhere", "pid": 1}')  # a killed holder's: taken over
    with held(folder):
        pass
    assert not theirs.exists()


def test_a_waiting_run_takes_the_folder_once_its_holder_ends(tmp_path):
    folder = tmp_path / "out"
    proc = holder(folder, 1.0)
    told = []
    start = time.monotonic()
    with held(folder, waiting=told.append):
        waited = time.monotonic() - start  # the holder lets go 1 s after it said so
    assert proc.wait(timeout=30) == 0
    assert len(told) == 1 and f"pid {proc.pid}" in told[0] and "waiting" in told[0]
    assert waited > 0.8 and list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("verb", [["dataset", "build", "quick", "--set", "samples=2"],
                                  ["design", "aperture", "--tiny", "--no-bench"]])
def test_a_second_run_into_a_busy_out_is_one_line(assert_refused, tmp_path, verb):
    folder = tmp_path / "out"
    proc = holder(folder, 60)
    try:
        assert_refused(*verb, "--out", folder, fragments=(str(folder), f"pid {proc.pid}", "another --out"))
    finally:
        proc.kill()
        proc.wait()
