"""An exported STL through a standard slicer (PrusaSlicer's command line), and what it prints."""

from __future__ import annotations

import math

import numpy as np
import pytest


def sliced(stl, out_dir, layer_mm=0.1, nozzle_mm=0.4):
    """G-code of ``stl`` from PrusaSlicer's command line (installed by ``setup.sh --test``)."""
    import shutil
    import subprocess

    slicer = shutil.which("prusa-slicer")
    if slicer is None:
        pytest.fail("prusa-slicer is not installed: ./setup.sh --test installs it")
    gcode = out_dir / (stl.stem + ".gcode")
    subprocess.run([slicer, "--export-gcode", "--layer-height", str(layer_mm), "--first-layer-height", str(layer_mm),
                    "--nozzle-diameter", str(nozzle_mm), "--skirts", "0", "--brim-width", "0",
                    "--output", str(gcode), str(stl)], check=True, capture_output=True, timeout=120)
    return gcode.read_text()


def printed(gcode: str):
    """Layers, extruded filament volume (mm^3) and the extruded moves' x and y extents (mm)."""
    layers = gcode.count(";LAYER_CHANGE")
    diameter = float(gcode.split("; filament_diameter = ")[1].split()[0])
    e, xs, ys, total = None, [], [], 0.0
    x = y = 0.0
    for line in gcode.splitlines():
        if line.startswith("G92") and " E" in line:
            e = 0.0
        if not line.startswith("G1 "):
            continue
        words = {w[0]: float(w[1:]) for w in line.split(";")[0].split()[1:]}
        x, y = words.get("X", x), words.get("Y", y)
        if "E" in words:
            if e is not None and words["E"] > e and ("X" in words or "Y" in words):
                total += words["E"] - e
                xs.append(x)
                ys.append(y)
            e = words["E"]
    return layers, total * math.pi * diameter**2 / 4, np.ptp(xs), np.ptp(ys)

