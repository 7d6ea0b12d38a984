"""The SVG reader: shapes, path commands, transforms, fill rules, paint, units, safety.

Every expected area and position is worked by hand from the SVG specification; the
mask's coordinates are SVG's with y flipped (origin at the viewBox centre, y up).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from shapely.geometry import Point, Polygon

from optisim.apertures.svg import FLATTEN_TOLERANCE_MM, parse_transform, read_svg_mask
from optisim.errors import OptisimError

ROOT = 'width="9mm" height="9mm" viewBox="-4.5 -4.5 9 9"'


def region(body: str, root: str = ROOT):
    data = f'<svg xmlns="http://www.w3.org/2000/svg" {root}>{body}</svg>'.encode()
    return read_svg_mask(data, "test.svg")


def flip(points) -> Polygon:
    """A polygon given in SVG coordinates (y down), as the mask sees it (y up)."""
    return Polygon([(x, -y) for x, y in points])


def same(a, b, tol: float = 1e-9) -> bool:
    return a.symmetric_difference(b).area <= tol


def curve_area(exact: float, curve_length: float) -> tuple[float, float]:
    """Bounds for the area of a shape whose curved edges of total length L are flattened.

    Chords lie inside a convex curve, within FLATTEN_TOLERANCE_MM of it: the area lost
    is at most that tolerance times L.
    """
    return exact - FLATTEN_TOLERANCE_MM * curve_length - 1e-12, exact + 1e-12


# ---------------------------------------------------------------------------------
# Shapes


def test_rect_polygon_polyline_and_flip():
    assert same(region('<rect x="1" y="-3" width="2" height="1" fill="white"/>'),
                flip([(1, -3), (3, -3), (3, -2), (1, -2)]))
    assert same(region('<polygon points="0,0 2,0 0,-2" fill="white"/>'), Polygon([(0, 0), (2, 0), (0, 2)]))
    # A polyline's fill closes it implicitly.
    assert region('<polyline points="0,0 2,0 2,2" fill="white"/>').area == pytest.approx(2.0)


def test_circle_ellipse_and_rounded_rect_areas():
    lo, hi = curve_area(math.pi * 4, 2 * math.pi * 2)
    circle = region('<circle cx="1" cy="-1" r="2" fill="white"/>')
    assert lo <= circle.area <= hi
    assert circle.centroid.x == pytest.approx(1) and circle.centroid.y == pytest.approx(1)
    lo, hi = curve_area(math.pi * 3 * 1.5, 2 * math.pi * 3)
    assert lo <= region('<ellipse rx="3" ry="1.5" fill="white"/>').area <= hi
    # Corners of radius (rx, ry) = (1, 0.5) remove (4 - pi) rx ry from the 4 x 3 rectangle.
    exact = 12 - (4 - math.pi) * 1 * 0.5
    lo, hi = curve_area(exact, 2 * math.pi)
    assert lo <= region('<rect x="-2" y="-1.5" width="4" height="3" rx="1" ry="0.5" fill="white"/>').area <= hi
    # ry defaults to rx; radii are clamped to half the sides (a 2 x 2 square with rx=5 is a circle).
    assert region('<rect width="2" height="2" rx="0.5" fill="white"/>').area == pytest.approx(
        4 - (4 - math.pi) * 0.25, rel=1e-4)
    lo, hi = curve_area(math.pi, 2 * math.pi)
    assert lo <= region('<rect width="2" height="2" rx="5" fill="white"/>').area <= hi


def test_degenerate_shapes_paint_nothing_and_negative_sizes_are_errors():
    assert region('<rect width="0" height="3" fill="white"/><circle r="0" fill="white"/>'
                  '<circle r="1" fill="white"/>').area == pytest.approx(math.pi, rel=2e-4)
    with pytest.raises(OptisimError, match="negative r"):
        region('<circle r="-1" fill="white"/>')


# ---------------------------------------------------------------------------------
# Path data


def test_path_lines_all_command_forms_agree():
    absolute = region('<path fill="white" d="M0,0 L2,0 L2,1 L0,1 Z"/>')
    for d in ["m0,0 l2,0 l0,1 l-2,0 z", "M0 0 H2 V1 H0 Z", "m0 0 h2 v1 h-2 z",
              "M0,0 2,0 2,1 0,1 z",  # implicit lineto after moveto
              "m0,0 2,0 0,1 -2,0z", "M0-0L2-0 2 1 0 1Z", "M0,0L2,0,2,1,0,1Z"]:
        assert same(region(f'<path fill="white" d="{d}"/>'), absolute), d
    assert absolute.area == pytest.approx(2.0)


def test_cubic_and_quadratic_areas_and_smooth_reflection():
    # x(t) = 3t^2 - 2t^3, y(t) = 3t(1-t): the area under the cubic is 18 * B(3, 3) = 0.6.
    # The flattened curve lies within the tolerance of the curve, whose length is below
    # its control polygon's (3 here): the area is within 3 tolerances.
    tol = 3 * FLATTEN_TOLERANCE_MM
    assert region('<path fill="white" d="M0,0 C0,1 1,1 1,0 Z"/>').area == pytest.approx(0.6, abs=tol)
    assert region('<path fill="white" d="m0,0 c0,1 1,1 1,0 z"/>').area == pytest.approx(0.6, abs=tol)
    # S reflects (1, 1) about (1, 0) to (1, -1): a mirrored second lobe, 0.6 more.
    both = region('<path fill="white" d="M0,0 C0,1 1,1 1,0 S2,-1 2,0 Z"/>')
    assert both.area == pytest.approx(1.2, abs=2 * tol)
    assert both.bounds == pytest.approx((0, -0.75, 2, 0.75), abs=FLATTEN_TOLERANCE_MM)
    # A parabola over a chord of 2 with peak height 1 encloses 2/3 * 2 * 1.
    assert region('<path fill="white" d="M0,0 Q1,-2 2,0 Z"/>').area == pytest.approx(4 / 3, abs=2 * tol)
    # T reflects (1, -2) about (2, 0) to (3, 2): a mirrored lobe.
    assert region('<path fill="white" d="M0,0 Q1,-2 2,0 T4,0 Z"/>').area == pytest.approx(8 / 3, abs=4 * tol)
    assert region('<path fill="white" d="M0,0 q1,-2 2,0 t2,0 z"/>').area == pytest.approx(8 / 3, abs=4 * tol)
    # S after a line uses the current point as its first control point.
    assert same(region('<path fill="white" d="M0,0 L0,-1 S1,-1 1,0 Z"/>'),
                region('<path fill="white" d="M0,0 L0,-1 C0,-1 1,-1 1,0 Z"/>'))


@pytest.mark.parametrize("theta", [0.5, 1.5, 3.0])
def test_arc_path_area_is_the_analytic_circle_segment(theta):
    r = 2.0
    x1, y1 = r * math.cos(-theta / 2), r * math.sin(-theta / 2)
    x2, y2 = r * math.cos(theta / 2), r * math.sin(theta / 2)
    segment = r * r / 2 * (theta - math.sin(theta))
    small = region(f'<path fill="white" d="M{x1},{y1} A{r},{r} 0 0,1 {x2},{y2} Z"/>')
    large = region(f'<path fill="white" d="M{x1},{y1} A{r},{r} 0 1,0 {x2},{y2} Z"/>')
    lo, hi = curve_area(segment, r * theta)
    assert lo <= small.area <= hi
    lo, hi = curve_area(math.pi * r * r - segment, r * (2 * math.pi - theta))
    assert lo <= large.area <= hi
    # The small arc bulges towards +x (the centre is the origin).
    assert small.bounds[2] == pytest.approx(r, abs=FLATTEN_TOLERANCE_MM)


def test_arc_radius_correction_flags_without_separators_and_rotation():
    # Radii too small to join the ends are scaled up: a half disc of radius 1.
    lo, hi = curve_area(math.pi / 2, math.pi)
    assert lo <= region('<path fill="white" d="M-1,0 A0.1,0.1 0 0 1 1,0 Z"/>').area <= hi
    # Flags written without separators ("a1 1 0 102 0" = rx ry rot large=1 sweep=0 x y): a full circle.
    lo, hi = curve_area(math.pi, 2 * math.pi)
    assert lo <= region('<path fill="white" d="M-1,0 a1 1 0 102 0 a1 1 0 10-2 0z"/>').area <= hi
    # A rotated elliptical arc pair: an ellipse of semi-axes 2 and 1 rotated by 30 degrees.
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    d = f"M{2 * c},{2 * s} A2,1 30 1,1 {-2 * c},{-2 * s} A2,1 30 1,1 {2 * c},{2 * s} Z"
    ellipse = region(f'<path fill="white" d="{d}"/>')
    lo, hi = curve_area(2 * math.pi, 10.0)  # the perimeter of a 2 x 1 ellipse is 9.69
    assert lo <= ellipse.area <= hi
    # Its far point lies along 30 degrees below the x axis once y is flipped.
    far = max(ellipse.exterior.coords, key=lambda p: math.hypot(*p))
    assert abs(math.degrees(math.atan2(abs(far[1]), abs(far[0])))) == pytest.approx(30, abs=0.5)


def test_subpath_after_close_starts_at_the_subpath_start():
    # After Z the pen is back at (0,0): the relative l moves from there.
    two = region('<path fill="white" d="M0,0 h1 v1 h-1 z m2,0 h1 v1 h-1 z"/>')
    assert two.area == pytest.approx(2.0) and two.bounds == pytest.approx((0, -1, 3, 0))


@pytest.mark.parametrize("d, fragment", [
    ("0,0 L1,1", "does not start with a command"),
    ("M0,0 L1", "malformed path data"),
    ("M0,0 X1,1", "unknown path command"),
    ("M0,0 A1,1 0 2 0 1,1", "bad arc flag"),
])
def test_bad_path_data_is_refused(d, fragment):
    with pytest.raises(OptisimError, match=fragment):
        region(f'<path id="p1" fill="white" d="{d}"/>')


# ---------------------------------------------------------------------------------
# Transforms


def test_rotated_rect_lands_where_rotation_puts_it():
    angle = math.radians(30)
    corners = [(-1, -0.5), (1, -0.5), (1, 0.5), (-1, 0.5)]
    rotated = [(x * math.cos(angle) - y * math.sin(angle) + 1, x * math.sin(angle) + y * math.cos(angle) + 2)
               for x, y in corners]
    got = region('<rect x="-1" y="-0.5" width="2" height="1" fill="white" transform="translate(1,2) rotate(30)"/>')
    assert got.area == pytest.approx(2.0)
    assert same(got, flip(rotated))


def test_transform_functions_and_lists():
    point = np.array([1.0, 0.0, 1.0])
    assert parse_transform("rotate(90)") @ point == pytest.approx([0, 1, 1])
    assert parse_transform("rotate(90 1 1)") @ np.array([2.0, 1.0, 1.0]) == pytest.approx([1, 2, 1])
    assert parse_transform("scale(2 3)") @ np.array([1.0, 1.0, 1.0]) == pytest.approx([2, 3, 1])
    assert parse_transform("skewX(45)") @ np.array([0.0, 1.0, 1.0]) == pytest.approx([1, 1, 1])
    assert parse_transform("skewY(45)") @ np.array([1.0, 0.0, 1.0]) == pytest.approx([1, 1, 1])
    assert parse_transform("matrix(1 2 3 4 5 6)") @ np.array([1.0, 1.0, 1.0]) == pytest.approx([9, 12, 1])
    # A list applies right to left: scale first, then translate.
    assert parse_transform("translate(10) , scale(2)") @ point == pytest.approx([12, 0, 1])
    with pytest.raises(OptisimError, match="cannot parse transform"):
        parse_transform("spin(3)")
    with pytest.raises(OptisimError, match="takes 6 numbers"):
        parse_transform("matrix(1 2 3)")


def test_nested_groups_compose_transforms():
    body = ('<g transform="translate(1 0)"><g transform="scale(2)">'
            '<rect x="0" y="0" width="1" height="0.5" fill="white"/></g></g>')
    assert same(region(body), flip([(1, 0), (3, 0), (3, 1), (1, 1)]))
    skewed = region('<rect width="1" height="1" fill="white" transform="skewX(45)"/>')
    assert same(skewed, flip([(0, 0), (1, 0), (2, 1), (1, 1)]))


# ---------------------------------------------------------------------------------
# Fill rules and paint


def star(radius: float = 3.0) -> str:
    points = [(radius * math.sin(math.radians(144 * k)), -radius * math.cos(math.radians(144 * k))) for k in range(5)]
    return "M" + " L".join(f"{x},{y}" for x, y in points) + " Z"


def test_star_fill_rules_are_exact():
    big_r = 3.0
    small_r = big_r * math.cos(math.radians(72)) / math.cos(math.radians(36))  # inner pentagon's circumradius
    star_area = 5 * big_r * small_r * math.sin(math.radians(36))
    pentagon = 2.5 * small_r**2 * math.sin(math.radians(72))
    nonzero = region(f'<path fill="white" d="{star()}"/>')
    evenodd = region(f'<path fill="white" fill-rule="evenodd" d="{star()}"/>')
    assert nonzero.area == pytest.approx(star_area, rel=1e-9)
    assert evenodd.area == pytest.approx(star_area - pentagon, rel=1e-9)
    assert nonzero.contains(Point(0, 0)) and not evenodd.contains(Point(0, 0))  # the pentagon at the centre
    # The rule can come from a group's style, inherited.
    styled = region(f'<g style="fill-rule: evenodd; fill: #fff"><path d="{star()}"/></g>')
    assert styled.area == pytest.approx(star_area - pentagon, rel=1e-9)


def test_ring_direction_decides_nonzero_holes():
    outer = "M-3,-3 H3 V3 H-3 Z"
    same_way, other_way = "M-1,-1 H1 V1 H-1 Z", "M-1,-1 V1 H1 V-1 Z"
    assert region(f'<path fill="white" d="{outer} {same_way}"/>').area == pytest.approx(36)
    assert region(f'<path fill="white" d="{outer} {other_way}"/>').area == pytest.approx(32)
    assert region(f'<path fill="white" fill-rule="evenodd" d="{outer} {same_way}"/>').area == pytest.approx(32)


def test_paint_order_colours_and_inheritance():
    # Open disc, then a dark square painted over it, then a light dot inside the square.
    body = ('<circle r="3" fill="white"/><rect x="-1" y="-1" width="2" height="2" fill="#000"/>'
            '<circle r="0.5" fill="rgb(255, 255, 255)"/>')
    got = region(body)
    lo, hi = curve_area(math.pi * 9 - 4 + math.pi * 0.25, 2 * math.pi * 3.5)
    assert lo <= got.area <= hi + FLATTEN_TOLERANCE_MM * math.pi
    for colour in ["white", "#fff", "#FFFFFF", "rgb(100%,100%,100%)", "ivory", "lightgrey", "WHITE"]:
        assert region(f'<rect width="1" height="1" fill="{colour}"/>').area == pytest.approx(1), colour
    for colour in ["black", "navy", "#333", "rgb(10,10,10)"]:
        assert region(f'<rect width="2" height="2" fill="white"/><rect width="1" height="1" fill="{colour}"/>'
                      ).area == pytest.approx(3), colour
    # The SVG default fill is black; fill="none" paints nothing.
    assert region('<rect width="2" height="2" fill="white"/><rect width="1" height="1"/>').area == pytest.approx(3)
    assert region('<rect width="2" height="2" fill="white"/><rect width="1" height="1" fill="none"/>'
                  ).area == pytest.approx(4)
    # style beats the attribute; a child inherits the group's fill unless it sets its own.
    assert region('<rect width="1" height="1" fill="black" style="fill:white"/>').area == pytest.approx(1)
    assert region('<g fill="white"><rect width="1" height="1"/><rect x="2" width="1" height="1" fill="inherit"/>'
                  '<rect x="-3" width="1" height="1" fill="black"/></g>').area == pytest.approx(2)
    assert region('<g style="color:white"><rect width="1" height="1" fill="currentColor"/></g>'
                  ).area == pytest.approx(1)


def test_hidden_content_paints_nothing():
    assert region('<rect width="1" height="1" fill="white"/><g display="none"><circle r="3" fill="white"/></g>'
                  ).area == pytest.approx(1)
    assert region('<rect width="1" height="1" fill="white"/><circle r="3" fill="white" style="display:none"/>'
                  ).area == pytest.approx(1)
    assert region('<rect width="1" height="1" fill="white"/><g visibility="hidden"><circle r="3" fill="white"/>'
                  '<rect x="-2" width="1" height="1" fill="white" visibility="visible"/></g>').area == pytest.approx(2)
    assert region('<rect width="1" height="1" fill="white"/><circle r="3" fill="white" opacity="0"/>'
                  ).area == pytest.approx(1)


def test_strokes_paint_their_outline():
    # A 4 mm line, 0.5 mm wide: butt caps cover 4 x 0.5, round caps add a 0.25 mm disc.
    line = '<line x1="-2" y1="0" x2="2" y2="0" stroke="white" stroke-width="0.5" stroke-linecap="{}"/>'
    assert region(line.format("butt")).area == pytest.approx(2.0, rel=1e-9)
    assert region(line.format("square")).area == pytest.approx(4.5 * 0.5, rel=1e-9)
    lo, hi = curve_area(2.0 + math.pi * 0.0625, 2 * math.pi * 0.25)
    assert lo <= region(line.format("round")).area <= hi
    # A closed square outline of side 2, stroke 0.2 with mitre joins: 2.2^2 - 1.8^2.
    assert region('<rect x="-1" y="-1" width="2" height="2" fill="none" stroke="white" stroke-width="0.2"/>'
                  ).area == pytest.approx(2.2**2 - 1.8**2, rel=1e-9)
    # Widths take units like any length: 1 pt = 96/72 user units (1 user unit = 1 mm here).
    assert region('<line x1="-2" x2="2" stroke="white" style="stroke-width:0.75pt"/>', 'viewBox="-4.5 -4.5 9 9"'
                  ).area == pytest.approx(4 * 0.75 * 96 / 72, rel=1e-9)
    # The stroke is painted after the fill: a dark outline on a light square shrinks it.
    assert region('<rect x="-1" y="-1" width="2" height="2" fill="white" stroke="black" stroke-width="0.2"/>'
                  ).area == pytest.approx(1.8**2, rel=1e-9)


# ---------------------------------------------------------------------------------
# Units and the frame


@pytest.mark.parametrize("root, side_mm", [
    ('width="0.9cm" height="0.9cm" viewBox="0 0 90 90"', 1.0),  # 0.1 mm per user unit
    ('width="9mm" height="9mm" viewBox="0 0 9 9"', 10.0),
    ('width="1in" height="1in" viewBox="0 0 254 254"', 1.0),
    ('width="72pt" height="72pt" viewBox="0 0 254 254"', 1.0),
    ('width="96" height="96" viewBox="0 0 254 254"', 1.0),  # unitless = px, 96 per inch
    ('width="96px" height="96px" viewBox="0 0 254 254"', 1.0),
    ('viewBox="0 0 100 100"', 10.0),  # no physical size: user units are mm
    ('width="100%" height="100%" viewBox="0 0 100 100"', 10.0),
])
def test_root_units_scale_user_units(root, side_mm):
    got = region('<rect x="0" y="0" width="10" height="10" fill="white"/>', root)
    assert got.area == pytest.approx(side_mm**2, rel=1e-9)


def test_origin_is_the_viewbox_centre():
    # viewBox 0 0 9 9: the centre (4.5, 4.5) becomes (0, 0).
    got = region('<rect x="4" y="1" width="1" height="1" fill="white"/>', 'width="9mm" height="9mm" viewBox="0 0 9 9"')
    assert got.bounds == pytest.approx((-0.5, 2.5, 0.5, 3.5))
    # No viewBox: the viewport's centre, in px.
    got = region('<rect x="0" y="0" width="96" height="96" fill="white"/>', 'width="50.8mm" height="50.8mm"')
    assert got.bounds == pytest.approx((-25.4, 0, 0, 25.4))


def test_shape_lengths_with_units():
    # r="1mm" is 96 / 25.4 user units; with 1 user unit = 1 mm that is a 3.78 mm radius, as SVG says.
    radius = 96 / 25.4
    lo, hi = curve_area(math.pi * radius**2, 2 * math.pi * radius)
    assert lo <= region('<circle r="1mm" fill="white"/>', 'viewBox="-10 -10 20 20"').area <= hi
    with pytest.raises(OptisimError, match="percentages"):
        region('<rect width="50%" height="1" fill="white"/>')


# ---------------------------------------------------------------------------------
# What a mask cannot hold, and unsafe XML


@pytest.mark.parametrize("body, fragment", [
    ('<use href="#a"/>', "<use> is not supported"),
    ('<image href="x.png" width="1" height="1"/>', "<image> is not supported"),
    ('<text id="label">W</text>', "<text id='label'> is not supported"),
    ('<rect width="1" height="1" fill="white" clip-path="url(#c)"/>', "clip-path"),
    ('<g mask="url(#m)"><rect width="1" height="1" fill="white"/></g>', "uses mask"),
    ('<style>rect { fill: white }</style>', "<style> style sheets are not supported"),
    ('<rect width="1" height="1" fill="url(#grad)"/>', "gradients and patterns"),
    ('<rect width="1" height="1" fill="white" opacity="0.5"/>', "masks are binary"),
    ('<rect width="1" height="1" fill="white" fill-opacity="0.5"/>', "masks are binary"),
    ('<rect width="1" height="1" fill="chartreuse-ish"/>', "unknown fill colour"),
    ('<svg><rect width="1" height="1" fill="white"/></svg>', "<svg> is not supported"),
    ('<line x2="1" stroke="white" stroke-dasharray="1 1"/>', "dashed stroke"),
    ('<rect width="1" height="1" fill="white" fill-rule="winding"/>', "fill-rule"),
])
def test_unsupported_features_name_the_element(body, fragment):
    with pytest.raises(OptisimError, match=fragment.replace("(", r"\(").replace(")", r"\)")) as info:
        region(body)
    assert "\n" not in str(info.value) and "test.svg" in str(info.value)


def test_defs_and_metadata_are_not_painted():
    body = ('<title>t</title><metadata>m</metadata><defs><circle id="c" r="4" fill="white"/></defs>'
            '<rect width="1" height="1" fill="white"/><foreign:thing xmlns:foreign="urn:x"/>')
    assert region(body).area == pytest.approx(1)


BILLION_LAUGHS = b"""<?xml version="1.0"?>
<!DOCTYPE lolz [<!ENTITY lol "lol"><!ENTITY lol2 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
<!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">]>
<svg xmlns="http://www.w3.org/2000/svg"><desc>&lol3;</desc></svg>"""
EXTERNAL_ENTITY = b"""<?xml version="1.0"?>
<!DOCTYPE svg [<!ENTITY secret SYSTEM "file:///etc/passwd">]>
<svg xmlns="http://www.w3.org/2000/svg"><desc>&secret;</desc></svg>"""
PUBLIC_DTD = b"""<?xml version="1.0"?>
<!DOCTYPE svg PUBLIC "-//W3C//DTD SVG 1.1//EN" "http://www.w3.org/Graphics/SVG/1.1/DTD/svg11.dtd">
<svg xmlns="http://www.w3.org/2000/svg" viewBox="-4.5 -4.5 9 9"><circle r="1" fill="white"/></svg>"""


@pytest.mark.parametrize("data", [BILLION_LAUGHS, EXTERNAL_ENTITY, PUBLIC_DTD], ids=["laughs", "system", "dtd"])
def test_unsafe_xml_is_refused_before_expansion(data):
    with pytest.raises(OptisimError, match="refused unsafe XML") as info:
        read_svg_mask(data, "evil.svg")
    message = str(info.value)
    assert "\n" not in message and "lol" not in message and "root:" not in message
