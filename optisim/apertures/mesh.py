"""Masks as meshes: STL export for printing, and masks read back from STL/OBJ/PLY files.

Mesh coordinates are millimetres as seen from the sensor side: x right, y up, the
disc lying in z from 0 to its thickness (+z towards the sensor).
"""

from __future__ import annotations

import math
import numbers
from pathlib import Path

import numpy as np
import shapely
from shapely import affinity
from shapely.geometry.base import BaseGeometry

from ..errors import OptisimError
from ..io import atomic_path
from .core import FRAME_DIAMETER_MM, Aperture
from .geometry import polygons
from .printability import TOLERANCE_MM, check_printability, contact_points, printed_region, without_slivers


def export_stl(aperture: Aperture, path: str | Path, diameter_mm: float = 9.0, thickness_mm: float = 0.3,
               force: bool = False, *, nozzle_mm: float = 0.4):
    """Write the mask as a printable STL: the opaque disc minus the openings, extruded.

    Args:
        aperture: the mask.
        path: the ``.stl`` file to write (atomically).
        diameter_mm: outer diameter of the printed disc; openings keep their size, and
            a disc smaller than their extent is refused.
        thickness_mm: thickness of the disc.
        force: export a mask that fails :func:`check_printability`; points where
            openings meet are then closed with opaque dots one nozzle wide.
        nozzle_mm: the nozzle width the mask is checked against.

    Returns:
        The watertight ``trimesh.Trimesh`` that was written.

    Raises:
        OptisimError: bad sizes, openings beyond the disc, an unprintable mask without
            ``force``, nothing opaque to print, or a path that is not ``.stl``.
    """
    import trimesh

    path = Path(path)
    for value, what in ((diameter_mm, "disc diameter"), (thickness_mm, "thickness"), (nozzle_mm, "nozzle width")):
        if not (isinstance(value, numbers.Real) and math.isfinite(value) and value > 0):
            raise OptisimError(f"the {what} must be a positive number of millimetres, got {value}")
    if path.suffix.lower() != ".stl":
        raise OptisimError(f"{path}: the output must be an .stl file")
    extent = aperture.bounding_radius_mm
    if extent > diameter_mm / 2 + TOLERANCE_MM:
        raise OptisimError(f"the {diameter_mm:g} mm disc is smaller than the openings of {aperture.name}, which reach "
                           f"{extent:.3f} mm from the centre; use a diameter of at least {2 * extent:.2f} mm")
    report = check_printability(aperture, nozzle_mm, diameter_mm=diameter_mm)
    if not report.printable and not force:
        first = report.problems[0].message
        raise OptisimError(f"{aperture.name} is not printable with a {nozzle_mm:g} mm nozzle: {first} "
                           f"({len(report.problems)} problem(s); see 'optisim aperture check', or force the export)")
    solid = printed_region(aperture, diameter_mm, bridge_mm=nozzle_mm if force else None)
    if solid.is_empty:
        raise OptisimError(f"{aperture.name}: nothing to print in a {diameter_mm:g} mm disc (it is all open); "
                           "a larger diameter prints a ring around the openings")
    mesh = trimesh.util.concatenate([trimesh.creation.extrude_polygon(p, thickness_mm) for p in polygons(solid)])
    expected = solid.area * thickness_mm
    if contact_points(solid) or not (mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0
                                     and abs(mesh.volume - expected) <= 1e-6 * expected):
        raise RuntimeError(f"extruding {aperture.name} gave an invalid mesh (watertight={mesh.is_watertight}, "
                           f"volume {mesh.volume:.6f} vs {expected:.6f} mm^3)")
    with atomic_path(path) as tmp:
        mesh.export(tmp, file_type="stl")
    return mesh


def read_mesh_mask(path: Path) -> tuple[BaseGeometry, float]:
    """A mask from a mesh: the openings of its silhouette along the optical axis (z).

    The silhouette is the mesh's opaque region; the openings are what it leaves
    uncovered inside its convex outline: its holes, and notches cut into its rim.
    The origin is the centre of the silhouette's bounding box. The frame is the
    9 mm disc every mask shares when the openings fit in it (whatever diameter the
    part was printed at), else the printed disc (the larger side of that box).

    Returns:
        The open region (mm, origin at the centre) and the frame diameter.
    """
    import trimesh

    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as err:  # trimesh raises many types for unreadable files
        detail = " ".join(str(err).split())[:80]
        raise OptisimError(f"{path}: not a readable mesh ({type(err).__name__}: {detail})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise OptisimError(f"{path}: the mesh has no triangles")
    triangles = np.asarray(mesh.triangles)[:, :, :2]
    edge1, edge2 = triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0]
    area = 0.5 * np.abs(edge1[:, 0] * edge2[:, 1] - edge1[:, 1] * edge2[:, 0])
    triangles = triangles[area > 1e-12]  # walls along z project to nothing
    if not len(triangles):
        raise OptisimError(f"{path}: the mesh has no extent across the optical axis (z)")
    silhouette = shapely.union_all(shapely.polygons(triangles))
    min_x, min_y, max_x, max_y = silhouette.bounds
    silhouette = affinity.translate(silhouette, -(min_x + max_x) / 2, -(min_y + max_y) / 2)
    openings = silhouette.convex_hull.difference(silhouette)
    openings = without_slivers(openings)
    reach = float(np.hypot(*shapely.get_coordinates(openings).T).max()) if not openings.is_empty else 0.0
    frame = FRAME_DIAMETER_MM if reach <= FRAME_DIAMETER_MM / 2 + TOLERANCE_MM else max(max_x - min_x, max_y - min_y)
    return openings, float(frame)
