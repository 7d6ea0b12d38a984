"""Aperture masks: SVG or mesh files -> exact geometry -> raster masks; printability; STL.

A mask is described in millimetres as seen from the sensor side (origin at the
centre of its 9 mm frame disc, x right, y up). The renderer needs only
``load_aperture(name).raster(n)`` and the f-numbers; the benchmark adds
:func:`check_printability` and :func:`export_stl` before a mask is printed.

Example:
    >>> w = load_aperture("w")
    >>> w.raster(64).shape
    (64, 64)
    >>> check_printability(w).printable
    True
"""

from .core import BUILTIN_APERTURES, Aperture, aperture_dir, load_aperture
from .mesh import export_stl
from .printability import PrintProblem, PrintReport, check_printability

__all__ = ["BUILTIN_APERTURES", "Aperture", "PrintProblem", "PrintReport", "aperture_dir", "check_printability",
           "export_stl", "load_aperture"]
