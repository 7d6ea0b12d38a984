"""The render verbs end to end: files a standard OpenEXR reader opens, and bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

from conftest import assert_one_line_error


def read_y(path):
    import OpenEXR

    with OpenEXR.File(str(path)) as exr:
        assert list(exr.channels()) == ["Y"]
        return exr.channels()["Y"].pixels


def test_psf_bank_files(cli, tmp_path):
    out = tmp_path / "bank"
    result = cli("psf-bank", "--aperture", "zhou2", "--focus", "0.5", "--depths", "0.4:0.8:0.2", "--size", "33",
                 "--spp", "8", "--renderer", "mitsuba", "--out", out)
    assert result.code == 0, result.err
    meta = json.loads((out / "bank.json").read_text())
    assert meta["depths_m"] == [0.4, 0.6, 0.8]
    assert meta["aperture"] == "zhou2" and len(meta["aperture_sha256"]) == 64
    assert meta["focus_distance_m"] == 0.5 and meta["wavelength_m"] == 850e-9
    assert meta["pixel_pitch_m"] == 4.86e-6 and meta["variant"] == "llvm_ad_mono"
    for name in meta["files"]:
        psf = read_y(out / name)
        assert psf.shape == (33, 33) and psf.dtype == np.float32
        assert psf.sum() == pytest.approx(1.0, abs=1e-5) and psf.min() >= 0
    assert (out / "contact_sheet.png").stat().st_size > 1000


def test_several_banks_in_one_call(cli, tmp_path):
    result = cli("psf-bank", "--aperture", "pinhole,open", "--focus", "0.25,0.75", "--depths", "0.5,1",
                 "--preset", "small", "--size", "41", "--bandwidth", "40", "--out", tmp_path)
    assert result.code == 0, result.err
    banks = sorted(p.name for p in tmp_path.iterdir() if not p.name.startswith("."))
    assert banks == ["open_zf0.25", "open_zf0.75", "pinhole_zf0.25", "pinhole_zf0.75"]
    meta = json.loads((tmp_path / "open_zf0.75" / "bank.json").read_text())
    assert meta["focus_distance_m"] == 0.75 and meta["psf_model"].startswith("fresnel-wave")
    assert meta["bandwidth_m"] == pytest.approx(40e-9) and len(meta["wavelengths_m"]) > 1
    assert min(meta["light_in_patch"]) >= 0.9


def test_a_patch_that_crops_the_blur_is_refused(cli, tmp_path):
    """At 2.5 m the open mask's blur is 49 px: a 17 px patch would hold a crop of it."""
    result = cli("psf-bank", "--aperture", "open", "--depths", "0.5,2.5", "--size", "17", "--out", tmp_path / "b")
    assert_one_line_error(result, "--size 17", "2.5 m", "raise --size")
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("args, fragment", [
    (["--aperture", "hexagon"], "hexagon"),
    (["--depths", "2:1:0.1"], "empty"),
    (["--depths", "0.01:0.5:0.1"], "focal length"),
    (["--depths", "a:b:c"], "--depths"),
    (["--focus", "0.01"], "focus_distance"),
    (["--size", "32"], "odd"),
    (["--bandwidth", "-3"], "--bandwidth"),
])
def test_psf_bank_bad_input_is_one_line_and_writes_nothing(cli, tmp_path, args, fragment):
    out = tmp_path / "bank"
    result = cli("psf-bank", "--out", out, "--renderer", "wave", *args)
    assert_one_line_error(result, fragment)
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


@pytest.mark.skipif(os.geteuid() == 0, reason="root can write to read-only directories")
def test_unwritable_output(cli, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir(mode=0o500)
    result = cli("psf-bank", "--out", locked / "bank", "--renderer", "wave", "--depths", "1")
    assert_one_line_error(result, "not writable")


def test_output_under_a_file_is_refused(cli, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    result = cli("psf-bank", "--out", blocker / "bank", "--renderer", "wave", "--depths", "1")
    assert_one_line_error(result, "file")
    assert blocker.read_text() == "x"


def test_render_writes_intensity_and_depth(cli, tmp_path):
    out = tmp_path / "wall.exr"
    result = cli("render", "wall", "--set", "objects.wall.distance=1.25", "--spp", "8", "--out", out)
    assert result.code == 0, result.err
    image, depth = read_y(out), read_y(tmp_path / "wall_depth.exr")
    assert image.shape == depth.shape == (180, 320)
    assert image.max() > 0 and image.min() >= 0
    assert np.allclose(depth[90, 160], 1.25, rtol=1e-5)


def test_render_overwrite_that_fails_keeps_the_old_pair(cli, tmp_path, monkeypatch):
    """--overwrite over an earlier frame, the second file failing to write (disk full):
    the earlier intensity and depth are both still there, unchanged."""
    import optisim.io

    out, depth = tmp_path / "wall.exr", tmp_path / "wall_depth.exr"
    out.write_bytes(b"earlier intensity")
    depth.write_bytes(b"earlier depth")
    real, calls = optisim.io.write_exr, []
    def write_exr(path, image, **kw):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", str(path))
        real(path, image, **kw)
    monkeypatch.setattr(optisim.io, "write_exr", write_exr)
    result = cli("render", "wall", "--spp", "1", "--overwrite", "--out", out)
    assert_one_line_error(result, "No space left on device")
    assert len(calls) == 2
    assert (out.read_bytes(), depth.read_bytes()) == (b"earlier intensity", b"earlier depth")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["wall.exr", "wall_depth.exr"]


def test_render_refuses_a_non_exr_name(cli, tmp_path):
    assert_one_line_error(cli("render", "wall", "--out", tmp_path / "wall.png"), ".exr")
    assert list(tmp_path.iterdir()) == []
