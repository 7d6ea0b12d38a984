"""``psf-bank``, ``render`` and ``render-sequence`` on bad input: one line, exit 2, nothing written."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from optisim.io import read_exr
from optisim.optics.thin_lens import blur_diameter_px

from refusal import assert_refused  # noqa: F401  (fixture)

HEADER = '<svg xmlns="http://www.w3.org/2000/svg" width="9mm" height="9mm" viewBox="-4.5 -4.5 9 9">'


@pytest.mark.parametrize("args, fragments", [
    (["--focus", "inf"], ("--focus", "finite")),
    (["--focus", "nan"], ("--focus", "finite")),
    (["--focus", "0.0160001"], ("--depths/--focus", "px wide", "1025 px")),
    (["--size", "100001"], ("--size 100001", "--allow-large")),
    (["--size", "128"], ("--size 128", "odd")),
    (["--seed", "-1"], ("--seed", "at least 0")),
    (["--seed", str(2**32)], ("--seed", "less than 4294967296")),
    (["--spp", "0"], ("--spp",)),
    (["--depths", "0.3:2.5:0.0000001"], ("22000001 depths", "--allow-large")),
    (["--depths", "0.5,0.5001"], ("0.5 m and 0.5001 m", "1 mm")),
    (["--depths", "1,0.5,1"], ("1 m is given twice",)),
    (["--depths", "0.1"], ("--size 129", "0.1 m", "raise --size")),  # the wave PSF's light check
    (["--depths", "0.1", "--no-diffraction"], ("--size 129", "0.1 m", "would be cropped", "pass --size 2")),
    (["--depths", "0.02"], ("0.02 m", "more than the 1025 px", "--allow-large")),
    (["--focus", "0.501,0.502"], ("zf0.50",)),
    (["--renderer", "mitsuba", "--spp", "1000000"], ("23 PSFs of 129 x 129 px at 1000000 spp", "--allow-large")),
])
def test_psf_bank_refuses(assert_refused, tmp_path, args, fragments):
    assert_refused("psf-bank", "--renderer", "wave", "--depths", "0.3:2.5:0.1", "--out", tmp_path / "bank", *args,
            fragments=fragments)


def test_psf_bank_size_refusal_matches_eq1(assert_refused, tmp_path):
    """In ray optics the patch needed is the Eq. 1 blur disc of the open 9 mm stop plus a 2 px edge each side."""
    line = assert_refused("psf-bank", "--aperture", "open", "--no-diffraction", "--depths", "0.1",
                   "--out", tmp_path / "b", fragments=("--size 129",))
    blur = float(blur_diameter_px(0.1, 0.016, 16 / 9, 0.5, 4.86e-6))
    need = math.ceil(blur) + 4
    assert f"is {blur:.0f} px wide" in line and f"pass --size {need + 1 - need % 2} " in line


def test_the_patch_check_lets_through_a_psf_that_fits(cli, tmp_path):
    # at 2.5 m with Z_f = 0.5 m the open disc's blur is ~49 px: it fits 65 px, and the PSF's
    # energy reaches the patch's last ring only through diffraction's faint tail
    out = tmp_path / "b"
    assert cli("psf-bank", "--aperture", "open", "--renderer", "wave", "--depths", "2.5", "--size", "65",
               "--out", out).code == 0
    psf = read_exr(out / "psf_2.500m.exr")
    edge = np.concatenate([psf[0], psf[-1], psf[:, 0], psf[:, -1]])
    assert edge.sum() < 1e-3 * psf.sum()
    assert json.loads((out / "bank.json").read_text())["size_px"] == 65


def test_a_mask_outside_the_disc_is_one_line(assert_refused, tmp_path):
    mask = tmp_path / "outside.svg"
    mask.write_text(HEADER + '<circle cx="20" r="1" fill="white"/></svg>')
    assert_refused("psf-bank", "--aperture", mask, "--renderer", "wave", "--depths", "0.5", "--out", tmp_path / "b",
            fragments=("outside the 9 mm frame disc",))
    assert_refused("render", "wall", "--aperture", mask, "--out", tmp_path / "f.exr", fragments=("outside the 9 mm",))


@pytest.mark.parametrize("args, fragments", [
    (["--seed", "-1"], ("--seed",)),
    (["--focus", "inf"], ("--focus", "finite")),
    (["--set", "objects.wall.distance=0.01"], ("'wall'", "inside the focal length")),
    (["--set", "objects.wal.distance=1"], ("--set objects.wal.distance=1", "no object 'wal'", "wall")),
    (["--set", "camera.lens.focal_length=-1"], ("--set camera.lens.focal_length", "positive")),
    (["--set", "bad"], ("--set 'bad'", "key=value")),
    (["--spp", "1000000", "--preset", "small"], ("320 x 180 px at 1000000 spp", "--allow-large")),
])
def test_render_refuses(assert_refused, tmp_path, args, fragments):
    line = assert_refused("render", "wall", "--out", tmp_path / "f.exr", *args, fragments=fragments)
    assert "wall.toml" not in line or "wal'" not in line  # a --set mistake does not blame the scene file


def test_render_wants_an_exr_name(assert_refused, tmp_path):
    assert_refused("render", "wall", "--out", tmp_path / "f.png", fragments=(".exr",))


@pytest.mark.parametrize("args, fragments", [
    (["--fixed-rate", "1e6"], ("--fixed-rate 1e+06", "--allow-large")),
    (["--window", "1000"], ("--window 1000", "--allow-large")),
    (["--window", "0"], ("--window",)),
    (["--window", "nan"], ("--window", "finite")),
    (["--start", "-1"], ("--start",)),
    (["--fixed-rate", "1000", "--spp", "100000", "--preset", "small"], ("x 51 frames", "light paths")),
])
def test_render_sequence_refuses_before_rendering(assert_refused, tmp_path, args, fragments):
    assert_refused("render-sequence", "wall", "--out", tmp_path / "seq", *args, fragments=fragments)


def test_psf_banks_take_a_named_sensor_preset(cli, tmp_path):
    # the DAVIS346's 18.5 um pixels: the same blur (Eq. 1, metres on the sensor) spans
    # 18.5 / 4.86 times fewer pixels than on the full camera's
    from optisim.config import SENSOR_PRESETS

    widths = {}
    for preset in ("davis346", "full"):
        out = tmp_path / preset
        assert cli("psf-bank", "--aperture", "open", "--renderer", "wave", "--depths", "1.5", "--size", "65",
                   "--preset", preset, "--out", out).code == 0
        bank = json.loads((out / "bank.json").read_text())
        pitch = SENSOR_PRESETS[preset].pixel_pitch
        assert bank["pixel_pitch_m"] == pitch
        psf = read_exr(out / "psf_1.500m.exr")
        widths[preset] = 2 * np.sqrt((psf > 0.5 * psf.max()).sum() / np.pi)  # the disc's diameter, px
        expected = blur_diameter_px(1.5, 0.016, bank["aperture_f_number"], 0.5, pitch)
        assert widths[preset] == pytest.approx(expected, rel=0.2)
    assert widths["full"] / widths["davis346"] == pytest.approx(18.5 / 4.86, rel=0.2)
