"""``aperture`` verbs on masks that are too big, too complex or partly outside the stop."""

from __future__ import annotations

import math
import time

import pytest

from optisim.apertures import load_aperture

from refusal import assert_refused  # noqa: F401  (fixture)

HEADER = '<svg xmlns="http://www.w3.org/2000/svg" width="9mm" height="9mm" viewBox="-4.5 -4.5 9 9">'


def svg(tmp_path, body: str, name: str = "mask.svg"):
    path = tmp_path / name
    path.write_text(HEADER + body + "</svg>")
    return path


def test_a_square_is_clipped_to_the_9_mm_stop(cli, tmp_path):
    square = svg(tmp_path, '<rect x="-4.5" y="-4.5" width="9" height="9" fill="white"/>')
    aperture = load_aperture(square)
    disc = math.pi * 4.5**2
    chords = 1e-4 * 2 * math.pi * 4.5  # the stop is a polygon within 0.1 um of the circle: its area is that close
    assert disc - chords <= aperture.open_area_mm2 <= disc
    assert aperture.outside_area_mm2 == pytest.approx(81 - aperture.open_area_mm2, abs=1e-9)
    assert aperture.f_number(16.0) == pytest.approx(16 / 9, rel=1e-6)  # the stop, not the square's corners
    result = cli("aperture", "info", square)
    assert result.code == 0
    percent = float(result.out.split("(")[1].split(" %")[0])
    assert 99.99 <= percent <= 100.0
    assert f"{aperture.outside_area_mm2:.4f} mm^2 drawn outside" in result.out


@pytest.mark.parametrize("body, fragments", [
    ('<circle r="1e10" fill="white"/>', ("<circle>", "radius 1e+10")),
    ('<line x2="1" stroke="white" stroke-width="1e9"/>', ("stroke-width",)),
    ("".join(f'<rect x="{i % 100 * 0.05 - 2.5}" y="{i // 100 * 0.05 - 2.5}" width="0.02" height="0.02" '
             'fill="white"/>' for i in range(10_000)), ("10000 shapes", "5000")),
    ('<path fill="white" d="M0,0 ' + " ".join(f"L{math.cos(k * 1e-5):.4f},{math.sin(k * 1e-5):.4f}"
                                              for k in range(300_000)) + ' Z"/>', ("path segments", "200000")),
    ('<circle cx="30" r="1" fill="white"/>', ("outside the 9 mm frame disc",)),
])
def test_masks_beyond_the_limits_are_refused_quickly(assert_refused, tmp_path, body, fragments):
    mask = svg(tmp_path, body)
    started = time.perf_counter()
    assert_refused("aperture", "check", mask, fragments=(str(mask), *fragments))
    assert time.perf_counter() - started < 10  # the unbounded versions took 20 s to minutes


def test_check_summarises_unless_verbose(cli, tmp_path):
    slits = "".join(f'<rect x="{-3 + 0.3 * i}" y="-2" width="0.05" height="4" fill="white"/>' for i in range(20))
    mask = svg(tmp_path, slits)
    short, full = cli("aperture", "check", mask), cli("aperture", "check", mask, "--verbose")
    assert short.code == full.code == 1
    problems = len(full.out.splitlines()) - 1
    assert problems >= 20
    assert len(short.out.splitlines()) == 12  # the verdict, 10 problems, the count of the rest
    assert f"and {problems - 10} more (--verbose" in short.out


@pytest.mark.parametrize("args, fragments", [
    (["export", "w", "--out", "{d}/w.stl", "--diameter", "1e9"], ("--diameter 1e+09", "at most 100 mm")),
    (["export", "w", "--out", "{d}/w.stl", "--thickness", "nan"], ("--thickness",)),
    (["check", "w", "--nozzle", "inf"], ("--nozzle",)),
    (["info", "w", "--focal-length-mm", "1e300"], ("--focal-length-mm",)),
])
def test_aperture_sizes_are_bounded(assert_refused, tmp_path, args, fragments):
    assert_refused("aperture", *[a.format(d=tmp_path) for a in args], fragments=fragments)
