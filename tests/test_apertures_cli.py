"""``optisim aperture``: exit codes, outputs, and one-line errors with no file left behind."""

from __future__ import annotations

import re

import pytest
import trimesh
from PIL import Image

from optisim.apertures import load_aperture

from conftest import assert_one_line_error
from test_apertures import write_svg
from test_apertures_svg import BILLION_LAUGHS, EXTERNAL_ENTITY


def test_info_prints_the_apertures_numbers(cli):
    result = cli("aperture", "info", "zhou2", "--focal-length-mm", "35")
    assert result.code == 0, result.err
    zhou2 = load_aperture("zhou2")
    numbers = dict(re.findall(r"^(f-number|light f-number)\s+f/([\d.]+)", result.out, re.M))
    assert float(numbers["f-number"]) == pytest.approx(zhou2.f_number(35), abs=1e-3)
    assert float(numbers["light f-number"]) == pytest.approx(zhou2.light_f_number(35), abs=1e-3)
    assert f"{zhou2.open_area_mm2:.4f} mm^2" in result.out and zhou2.sha256 in result.out


def test_check_exit_codes(cli):
    ok = cli("aperture", "check", "w")
    assert ok.code == 0 and "w: 9 mm disc, 0.4 mm nozzle: printable" in ok.out
    bad = cli("aperture", "check", "levin", "--nozzle", "0.4")
    assert bad.code == 1 and "NOT printable" in bad.out and bad.out.count("meet only at a point") == 4
    assert cli("aperture", "check", "zhou2", "--diameter", "10").code == 0


@pytest.mark.parametrize("args, fragment", [
    (["aperture", "check", "w", "--nozzle", "-0.4"], "--nozzle must be a positive"),
    (["aperture", "check", "w", "--nozzle", "wide"], "invalid float value"),
    (["aperture", "check", "zhou3"], "unknown aperture 'zhou3'"),
    (["aperture", "check", "missing.svg"], "missing.svg: no such file"),
    (["aperture", "info", "w", "--focal-length-mm", "0"], "--focal-length-mm must be a positive"),
])
def test_bad_input_is_one_line_exit_2(cli, args, fragment):
    result = cli(*args)
    assert_one_line_error(result, fragment)
    assert result.code == 2


def test_unsafe_and_malformed_svgs_via_the_cli(cli, tmp_path):
    for name, data in [("laughs.svg", BILLION_LAUGHS), ("system.svg", EXTERNAL_ENTITY),
                       ("broken.svg", b"<svg xmlns='http://www.w3.org/2000/svg'><circle r='1'")]:
        path = tmp_path / name
        path.write_bytes(data)
        result = cli("aperture", "check", path)
        assert_one_line_error(result, name)
        assert result.code == 2
    empty = write_svg(tmp_path, '<circle r="2" fill="black"/>', "empty.svg")
    assert_one_line_error(cli("aperture", "info", empty), "no open area")


def test_export_writes_a_watertight_stl(cli, tmp_path):
    out = tmp_path / "prints" / "w.stl"
    result = cli("aperture", "export", "w", "--out", out, "--diameter", "10", "--thickness", "0.5")
    assert result.code == 0, result.err
    mesh = trimesh.load(out)
    assert mesh.is_watertight and mesh.bounds[1][2] == pytest.approx(0.5)
    assert mesh.bounds[1][0] == pytest.approx(5.0)
    assert f"{len(mesh.faces)} triangles" in result.out


@pytest.mark.parametrize("args, fragment", [
    (["levin"], "levin is not printable"),
    (["w", "--thickness", "-0.3"], "--thickness must be a positive"),
    (["w", "--diameter", "0"], "--diameter must be a positive"),
    (["w", "--diameter", "7"], "smaller than the openings"),
    (["w", "--nozzle", "0"], "--nozzle must be a positive"),
    (["open"], "nothing to print"),
])
def test_export_refusals_leave_no_file(cli, tmp_path, args, fragment):
    out = tmp_path / "out" / "mask.stl"
    result = cli("aperture", "export", *args, "--out", out)
    assert_one_line_error(result, fragment)
    assert not out.exists()
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_export_force_writes_an_unprintable_mask(cli, tmp_path):
    out = tmp_path / "zhou1.stl"
    result = cli("aperture", "export", "zhou1", "--out", out, "--force")
    assert result.code == 0, result.err
    assert trimesh.load(out).is_watertight


def test_show_writes_the_gallery(cli, tmp_path):
    result = cli("aperture", "show", "--out", tmp_path / "gallery")
    assert result.code == 0, result.err
    with Image.open(tmp_path / "gallery" / "apertures.png") as image:
        assert image.format == "PNG" and image.width > 800 and image.height > 600
    subset = cli("aperture", "show", "--out", tmp_path / "two", "--apertures", "w,pinhole")
    assert subset.code == 0 and (tmp_path / "two" / "apertures.png").is_file()


def test_show_with_a_bad_mask_writes_nothing(cli, tmp_path):
    result = cli("aperture", "show", "--out", tmp_path / "g", "--apertures", "w,nope")
    assert_one_line_error(result, "unknown aperture 'nope'")
    assert not (tmp_path / "g" / "apertures.png").exists()
