"""STL export (watertight, the right volume, in mm) and masks read back from meshes."""

from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from optisim.apertures import BUILTIN_APERTURES, check_printability, export_stl, load_aperture
from optisim.apertures.printability import contact_points, printed_region
from optisim.errors import OptisimError


THICKNESS = 0.3


def assert_solid(mesh: trimesh.Trimesh, expected_volume: float) -> None:
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    # The disc's chords and the openings' lose < 0.01 % each: well inside 0.1 %.
    assert mesh.volume == pytest.approx(expected_volume, rel=1e-3)


@pytest.mark.parametrize("name", BUILTIN_APERTURES)
def test_builtin_stl_is_watertight_with_the_volume_of_disc_minus_openings(tmp_path, name):
    aperture = load_aperture(name)
    printable = check_printability(aperture, diameter_mm=10).printable
    path = tmp_path / f"{name}.stl"
    export_stl(aperture, path, diameter_mm=10, thickness_mm=THICKNESS, force=not printable)
    mesh = trimesh.load(path)
    if printable:
        assert_solid(mesh, (math.pi * 25 - aperture.open_area_mm2) * THICKNESS)
    else:  # forced: each corner contact is closed by a nozzle-wide dot, half of it in the openings
        n = len(check_printability(aperture).corner_contacts)
        lo = (math.pi * 25 - aperture.open_area_mm2) * THICKNESS
        assert lo < mesh.volume <= lo + n * math.pi * 0.2**2 / 2 * THICKNESS * 1.01
        assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.bounds == pytest.approx(np.array([[-5, -5, 0], [5, 5, THICKNESS]]), abs=1e-6)


@pytest.mark.parametrize("name", ["pinhole", "zhou2", "w"])
def test_nine_mm_disc_like_the_paper(tmp_path, name):
    aperture = load_aperture(name)
    mesh = export_stl(aperture, tmp_path / "m.stl")  # defaults: 9 mm, 0.3 mm
    assert_solid(mesh, (math.pi * 4.5**2 - aperture.open_area_mm2) * THICKNESS)
    assert mesh.body_count == check_printability(aperture).rim_pieces


def test_unprintable_masks_are_refused_without_force(tmp_path):
    path = tmp_path / "levin.stl"
    with pytest.raises(OptisimError, match="levin is not printable.*meet only at a point"):
        export_stl(load_aperture("levin"), path)
    assert list(tmp_path.iterdir()) == []
    mesh = export_stl(load_aperture("levin"), path, force=True)
    assert path.is_file() and mesh.is_watertight and mesh.is_winding_consistent
    # The forced part has no point contacts left: it is a manifold solid.
    assert contact_points(printed_region(load_aperture("levin"), 9.0, bridge_mm=0.4)) == []


@pytest.mark.parametrize("kwargs, fragment", [
    ({"diameter_mm": 8.0}, "smaller than the openings"),
    ({"diameter_mm": -9.0}, "disc diameter must be a positive"),
    ({"thickness_mm": 0.0}, "thickness must be a positive"),
    ({"nozzle_mm": -0.4}, "nozzle width must be a positive"),
    ({"path": "w.obj"}, "must be an .stl file"),
])
def test_bad_export_arguments_leave_no_file(tmp_path, kwargs, fragment):
    path = tmp_path / kwargs.pop("path", "w.stl")
    with pytest.raises(OptisimError, match=fragment):
        export_stl(load_aperture("w"), path, **kwargs)
    assert list(tmp_path.iterdir()) == []


def test_all_open_disc_has_nothing_to_print(tmp_path):
    with pytest.raises(OptisimError, match="nothing to print"):
        export_stl(load_aperture("open"), tmp_path / "open.stl")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("name", ["zhou2", "w", "pinhole"])
def test_svg_to_stl_and_back_keeps_the_openings(tmp_path, name):
    aperture = load_aperture(name)
    path = tmp_path / f"{name}.stl"
    export_stl(aperture, path)
    back = load_aperture(path)
    assert back.name == name and back.frame_diameter_mm == 9.0
    assert back.open_area_mm2 == pytest.approx(aperture.open_area_mm2, rel=1e-4)
    assert back.open_region.symmetric_difference(aperture.open_region).area < 1e-4 * aperture.open_area_mm2
    # Same orientation in the raster too (zhou2 is not symmetric in any way).
    assert np.abs(back.raster(64) - aperture.raster(64)).max() < 0.01


@pytest.mark.parametrize("suffix", [".obj", ".ply"])
def test_other_mesh_formats_load_the_same_mask(tmp_path, suffix):
    mesh = export_stl(load_aperture("w"), tmp_path / "w.stl", diameter_mm=10)
    other = tmp_path / f"w{suffix}"
    mesh.export(other)
    back = load_aperture(other)
    assert back.frame_diameter_mm == 9.0  # the shared frame: the openings fit in it
    assert back.open_region.symmetric_difference(load_aperture("w").open_region).area < 1e-4


def test_a_mesh_with_openings_beyond_the_9mm_frame_keeps_them(tmp_path):
    # A 12 mm disc with a 10 mm hole: the opening reaches 5 mm, beyond the 9 mm frame.
    trimesh.creation.annulus(r_min=5.0, r_max=6.0, height=0.3, sections=256).export(tmp_path / "ring.stl")
    back = load_aperture(tmp_path / "ring.stl")
    assert back.frame_diameter_mm == pytest.approx(12.0, rel=1e-6)
    assert back.open_area_mm2 == pytest.approx(math.pi * 25, rel=1e-3)
    assert back.raster(120).sum() * 0.01 == pytest.approx(back.open_area_mm2, rel=0.02)


def test_unreadable_meshes_are_one_line_errors(tmp_path):
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"solid nonsense\nthis is not a facet\n")
    with pytest.raises(OptisimError, match="garbage.stl") as info:
        load_aperture(garbage)
    assert "\n" not in str(info.value)
    flat = tmp_path / "solid.stl"  # a plain disc with no openings has no open area
    trimesh.creation.cylinder(radius=4.5, height=0.3, sections=64).export(flat)
    with pytest.raises(OptisimError, match="no open area"):
        load_aperture(flat)
