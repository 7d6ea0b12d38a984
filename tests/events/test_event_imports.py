"""Reading, writing and converting event files never imports torch (seconds of start-up)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import REPO

from optisim.events import Events, write_events


def imports_torch(code: str, *argv: str) -> bool:
    """Whether ``code``, run in a fresh interpreter on this checkout, leaves torch imported."""
    check = code + "\nimport sys\nprint('torch' in sys.modules)\n"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])}
    out = subprocess.run([sys.executable, "-c", check, *argv], capture_output=True, text=True, cwd=REPO, env=env)
    assert out.returncode == 0, out.stderr
    return out.stdout.split()[-1] == "True"


@pytest.mark.parametrize("module", ["optisim.events", "optisim.events.formats", "optisim.events.dsec",
                                    "optisim.events.frames", "optisim.events.inputs", "optisim.cli",
                                    "optisim.cli.convert", "optisim.cli.events"])
def test_importing_the_event_file_modules_does_not_import_torch(module):
    assert not imports_torch(f"import {module}")


def test_convert_and_a_refused_events_run_do_not_import_torch(tmp_path):
    source = tmp_path / "in.h5"
    events = Events(np.array([1, 2, 3], np.uint16), np.array([0, 1, 2], np.uint16), np.array([10, 20, 30]),
                    np.array([1, 0, 1], np.uint8))
    write_events(source, events, height=4, width=4)
    frames = tmp_path / "frames.npz"
    np.savez(frames, frames=np.zeros((2, 4, 4), np.float32), t=np.array([0.0, 1e-3]))
    run = "from optisim.cli import main\nassert main(sys.argv[1:]) == {}\n"
    assert not imports_torch("import sys\n" + run.format(0), "convert", str(source), str(tmp_path / "out.npz"))
    # an existing output is refused before the emulator (and torch) loads
    assert not imports_torch("import sys\n" + run.format(2), "events", str(frames), "--out", str(source))


def test_the_emulator_is_still_served_by_the_package():
    import optisim.events
    import optisim.events.pixel

    assert optisim.events.EventEmulator is optisim.events.pixel.EventEmulator
    assert {"EventEmulator", "emulate", "log_intensity"} <= set(dir(optisim.events))
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        optisim.events.nothing  # noqa: B018
