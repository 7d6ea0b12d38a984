"""Printability: islands, thin features, corner contacts and openings outside the disc.

Masks are built to have exactly one kind of problem at a known place; the built-in
grids are checked against the diagonal contacts found in the published patterns.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from optisim.apertures import check_printability, load_aperture
from optisim.apertures.printability import contact_points
from optisim.errors import OptisimError

from conftest import REPO
from slicer import printed, sliced
from test_apertures import CELL, reference_grids, write_svg

# Masks designed by ``optisim design aperture`` and kept in the repository (README, Results)
DESIGNED = sorted((REPO / "apertures" / "designed").glob("*.svg"))


def mask(tmp_path, body: str, name: str = "mask.svg"):
    return load_aperture(write_svg(tmp_path, body, name))


@pytest.mark.parametrize("name", ["pinhole", "open", "zhou2", "w"])
def test_printable_builtins(name):
    report = check_printability(load_aperture(name))
    assert report.printable, report.summary()
    assert ": printable" in report.summary() and "NOT" not in report.summary()


@pytest.mark.parametrize("name", ["levin", "zhou1"])
def test_diagonal_cell_contacts_make_the_grids_unprintable(name):
    grid = reference_grids()[name]
    expected = set()
    for r in range(12):
        for q in range(12):
            block = grid[r:r + 2, q:q + 2]
            if block[0, 0] == block[1, 1] != block[0, 1] == block[1, 0]:  # a 2x2 checkerboard
                expected.add((round(-4.5 + (q + 1) * CELL, 3), round(4.5 - (r + 1) * CELL, 3)))
    assert expected, "the reference grid has diagonal contacts"
    report = check_printability(load_aperture(name))
    assert not report.printable
    found = {(round(x, 3), round(y, 3)) for x, y in (p.location_mm for p in report.corner_contacts)}
    assert found == expected
    assert all(p.kind == "corner-contact" for p in report.corner_contacts)
    assert not report.islands and not report.thin_features and not report.outside_disc
    assert "NOT printable" in report.summary() and len(report.summary().splitlines()) == 1 + len(expected)


def test_island_inside_an_annular_opening(tmp_path):
    aperture = mask(tmp_path, '<circle r="2" fill="white"/><circle r="1" fill="black"/>')
    report = check_printability(aperture)
    assert not report.printable and len(report.islands) == 1
    island = report.islands[0]
    assert math.hypot(*island.location_mm) < 1.0
    assert "fall out" in island.message and "3.14" in island.message  # its area, pi mm^2
    assert not report.thin_features and not report.corner_contacts


def test_a_piece_touching_the_rest_at_one_point_is_an_island(tmp_path):
    # A square ring opening, except its top-right corner block is opaque: the inner
    # square then touches the body only at its corner (1, 1).
    body = ('<rect x="-2" y="-2" width="4" height="4" fill="white"/>'
            '<rect x="-1" y="-1" width="2" height="2" fill="black"/>'
            '<rect x="1" y="-2" width="1" height="1" fill="black"/>')  # SVG y down: y in [-2, -1] is the top
    report = check_printability(mask(tmp_path, body))
    assert len(report.islands) == 1
    x, y = report.islands[0].location_mm
    assert -1 < x < 1 and -1 < y < 1
    assert [tuple(np.round(p.location_mm, 6)) for p in report.corner_contacts] == [(1.0, 1.0)]


def test_thin_features_are_found_and_measured(tmp_path):
    # Two openings 0.2 mm apart (a thin opaque wall), and a 0.3 mm wide slot.
    wall = mask(tmp_path, '<rect x="-2" y="-1" width="1.9" height="2" fill="white"/>'
                          '<rect x="0.1" y="-1" width="1.9" height="2" fill="white"/>', "wall.svg")
    report = check_printability(wall)
    assert [p.kind for p in report.problems] == ["thin-opaque"]
    assert abs(report.problems[0].location_mm[0]) < 0.1 + 1e-9
    assert "0.20 mm wide" in report.problems[0].message
    assert check_printability(wall, nozzle_mm=0.15).printable  # a finer nozzle prints it

    slot = mask(tmp_path, '<rect x="-2" y="-0.15" width="4" height="0.3" fill="white"/>', "slot.svg")
    report = check_printability(slot)
    assert [p.kind for p in report.problems] == ["thin-open"]
    assert "0.30 mm wide" in report.problems[0].message
    wide = mask(tmp_path, '<rect x="-2" y="-0.25" width="4" height="0.5" fill="white"/>', "wide.svg")
    assert check_printability(wide).printable


def test_a_thin_rim_is_a_thin_feature(tmp_path):
    report = check_printability(mask(tmp_path, '<circle r="4.3" fill="white"/>'))  # a 0.2 mm rim
    assert [p.kind for p in report.problems] == ["thin-opaque"]
    assert check_printability(mask(tmp_path, '<circle r="4.05" fill="white"/>', "ok.svg")).printable


def test_square_and_acute_corners_are_not_thin(tmp_path):
    # An L of square cells meeting along edges (0.7 mm, like the grids), and a triangle with a 30 degree tip.
    cells = mask(tmp_path, '<g fill="white"><rect width="0.7" height="0.7"/><rect x="0.7" width="0.7" height="0.7"/>'
                           '<rect x="0.7" y="0.7" width="0.7" height="0.7"/></g>', "cells.svg")
    assert check_printability(cells).printable
    tip = 3 * math.tan(math.radians(15))
    triangle = mask(tmp_path, f'<polygon points="-1.5,0 1.5,{-tip} 1.5,{tip}" fill="white"/>', "tip.svg")
    assert check_printability(triangle).printable


def test_openings_outside_the_disc(tmp_path):
    # openings beyond the 9 mm frame are cut by the stop; a smaller printed disc still reports them
    report = check_printability(mask(tmp_path, '<circle cx="3" r="1" fill="white"/>'), diameter_mm=7)
    assert [p.kind for p in report.outside_disc] == ["outside-disc"]
    assert report.outside_disc[0].location_mm[0] > 3.5
    assert "4.000 mm from the centre" in report.outside_disc[0].message
    assert not report.printable


def test_rim_pieces_and_diameter():
    # zhou2's corner cells reach the 9 mm edge: the rim is cut, the part prints in pieces.
    at_9 = check_printability(load_aperture("zhou2"))
    at_10 = check_printability(load_aperture("zhou2"), diameter_mm=10)
    assert at_9.printable and at_9.rim_pieces == 3 and "3 pieces" in at_9.summary()
    assert at_10.printable and at_10.rim_pieces == 1 and at_10.diameter_mm == 10
    assert check_printability(load_aperture("open")).rim_pieces == 0
    assert check_printability(load_aperture("open"), diameter_mm=10).rim_pieces == 1


@pytest.mark.parametrize("nozzle", [0.0, -0.4, float("nan"), float("inf")])
def test_bad_nozzle_is_refused(nozzle):
    with pytest.raises(OptisimError, match="nozzle width must be a positive number"):
        check_printability(load_aperture("w"), nozzle)


def test_contact_points_of_a_checkerboard(tmp_path):
    board = mask(tmp_path, '<g fill="white"><rect x="-1" y="-1" width="1" height="1"/>'
                           '<rect x="0" y="0" width="1" height="1"/></g>')
    assert [tuple(np.round(p, 9)) for p in contact_points(board.open_region)] == [(0.0, 0.0)]
    assert contact_points(load_aperture("zhou2").open_region) == []


def test_designed_masks_meet_the_constraints_they_were_designed_under():
    """What the design's projection guarantees: printable at the 0.4 mm nozzle, at least
    15 % of the disc open, and not centrosymmetric (their depth range crosses focus)."""
    from optisim.design.optimise import DesignSettings
    from optisim.design.symmetry import tells_front_from_back

    assert DESIGNED, "apertures/designed/ holds no mask"
    for path in DESIGNED:
        aperture = load_aperture(path)
        report = check_printability(aperture, DesignSettings.nozzle_mm)
        assert report.printable, f"{path.name}: {report.summary()}"
        assert aperture.open_fraction >= DesignSettings.min_open_fraction
        assert tells_front_from_back(aperture.raster(256))


@pytest.mark.parametrize("name, force", [("pinhole", False), ("zhou2", False), ("w", False),
                                         ("zhou1", True), ("levin", True),
                                         *(pytest.param(str(path), False, id=f"designed-{path.stem}") for path in DESIGNED)])
def test_exported_masks_slice_in_a_standard_slicer(tmp_path, name, force):
    """The STL a user prints, through PrusaSlicer: every layer of the 0.3 mm disc is
    printed, the filament it lays down is the mesh's volume (no feature dropped as too
    thin or lost to a broken mesh), and the print spans the 9 mm disc."""
    from optisim.apertures import export_stl

    stl = tmp_path / f"{Path(name).stem}.stl"
    mesh = export_stl(load_aperture(name), stl, diameter_mm=9.0, thickness_mm=0.3, force=force)
    layers, volume, width, height = printed(sliced(stl, tmp_path))
    assert layers == 3
    assert volume == pytest.approx(mesh.volume, rel=0.12)
    # the outer perimeter's centre line lies half an extrusion width (0.45 mm) inside the rim
    assert 9.0 - 0.45 - 0.1 <= width <= 9.0 and 9.0 - 0.45 - 0.1 <= height <= 9.0
