"""``optisim plot blur-sensitivity``: the paper's Fig. 3 and its table, from Eq. 7."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from PIL import Image

from conftest import assert_one_line_error


def test_fig3_table_is_eq7_for_every_curve(cli, tmp_path):
    result = cli("plot", "blur-sensitivity", "--out", tmp_path)
    assert result.code == 0, result.err
    with Image.open(tmp_path / "blur_sensitivity.png") as image:
        assert image.format == "PNG" and image.width > 600
    with open(tmp_path / "blur_sensitivity.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    header, data = rows[0], np.array(rows[1:], dtype=float)
    assert header[0] == "Z [m]"
    z = data[:, 0]
    assert z[0] == pytest.approx(0.5) and z[-1] == pytest.approx(3.0) and np.all(np.diff(z) > 0)
    curves = {}
    for k, name in enumerate(header[1:], start=1):
        assert name.startswith("ds/dZ [um/m] ")
        f_mm, n = (float(v) for v in name.removeprefix("ds/dZ [um/m] f=").split("mm N="))
        curves[(f_mm, n)] = data[:, k]
    # Top panel: N in 1.4 .. 16 at f = 35 mm; bottom: f in 8 .. 50 mm at N = 16.
    assert {n for f, n in curves if f == 35} == {1.4, 2, 2.8, 4, 5.6, 8, 16}
    assert {f for f, n in curves if n == 16} == {8, 12, 16, 25, 35, 50}
    zf = 0.5
    for (f_mm, n), values in curves.items():
        f = f_mm / 1000
        by_hand = f * f * zf / (n * (zf - f) * z * z) * 1e6  # Eq. 7 in um per m
        assert np.allclose(values, by_hand, rtol=1e-5)
    # Sensitivity falls as 1/Z^2, with N and with shorter focal lengths.
    assert curves[(35, 1.4)][0] / curves[(35, 1.4)][-1] == pytest.approx(36, rel=1e-4)
    assert curves[(35, 1.4)][0] > curves[(35, 16)][0] and curves[(50, 16)][0] > curves[(8, 16)][0]


def test_bad_focus_is_refused_with_nothing_written(cli, tmp_path):
    result = cli("plot", "blur-sensitivity", "--out", tmp_path / "fig", "--focus", "0.01")
    assert_one_line_error(result, "focus distance must exceed")
    assert not (tmp_path / "fig" / "blur_sensitivity.png").exists()
