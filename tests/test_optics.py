"""Thin-lens optics against values worked by hand and against calculus."""

from __future__ import annotations

import numpy as np
import pytest

from optisim import optics

F, N, ZF, PITCH = 0.016, 0.016 / 0.009, 0.5, 4.86e-6


def test_eq1_matches_hand_worked_pixels():
    # s = f^2/N |Z-Zf| / (Z (Zf-f)) with f = 16 mm, D = 9 mm, Zf = 0.5 m, 4.86 um pixels:
    # at 1 m: 0.016 * 0.009 * 0.5 / (1 * 0.484) = 1.4876e-4 m = 30.6 px
    assert optics.blur_diameter_px(1.0, F, N, ZF, PITCH) == pytest.approx(30.6, abs=0.05)
    assert optics.blur_diameter_px(2.5, F, N, ZF, PITCH) == pytest.approx(48.9, abs=0.1)
    assert optics.blur_diameter_px(1e9, F, N, ZF, PITCH) == pytest.approx(61.2, abs=0.05)
    assert optics.blur_diameter(ZF, F, N, ZF) == 0.0


def test_blur_is_symmetric_in_sign_only():
    z = np.array([0.3, 0.4, 0.6, 2.0])
    signed = optics.signed_blur_diameter(z, F, N, ZF)
    assert np.all(signed[:2] < 0) and np.all(signed[2:] > 0)
    assert np.allclose(np.abs(signed), optics.blur_diameter(z, F, N, ZF))


def test_sensitivity_is_the_derivative_of_eq1():
    z = np.linspace(0.6, 3.0, 25)
    h = 1e-6
    numeric = (optics.blur_diameter(z + h, F, N, ZF) - optics.blur_diameter(z - h, F, N, ZF)) / (2 * h)
    assert np.allclose(optics.blur_sensitivity(z, F, N, ZF), numeric, rtol=1e-6)


def test_eq8_is_the_far_focus_limit_of_eq7():
    z = np.linspace(1.0, 3.0, 5)
    exact = optics.blur_sensitivity(z, F, N, 1e6)
    approx = optics.blur_sensitivity(z, F, N, 1e6, far_focus=True)
    assert np.allclose(exact, approx, rtol=1e-6)
    # at Zf = 0.5 m the two differ by exactly Zf / (Zf - f)
    ratio = optics.blur_sensitivity(z, F, N, ZF) / optics.blur_sensitivity(z, F, N, ZF, far_focus=True)
    assert np.allclose(ratio, ZF / (ZF - F))


def test_depth_from_blur_inverts_eq1_beyond_focus():
    z = np.linspace(0.51, 3.0, 40)
    s = optics.blur_diameter(z, F, N, ZF)
    assert np.allclose(optics.depth_from_blur(s, F, N, ZF), z, rtol=1e-12)
    assert np.isinf(optics.depth_from_blur(optics.far_blur_diameter(F, N, ZF), F, N, ZF))


def test_sensor_distance_obeys_the_lens_equation():
    v = optics.sensor_distance(F, np.array([0.25, 0.5, 0.75]))
    assert np.allclose(1 / v + 1 / np.array([0.25, 0.5, 0.75]), 1 / F)


def test_airy_disc_of_the_pinhole():
    # design notes: f/16 at 850 nm -> Airy disc diameter 33 um, about 7 px of 4.86 um
    diameter = 2 * optics.airy_radius(850e-9, 16.0)
    assert diameter == pytest.approx(33.2e-6, rel=0.01)
    assert diameter / PITCH == pytest.approx(6.8, abs=0.1)
    assert 2 * optics.airy_radius(850e-9, 16 / 9) == pytest.approx(3.7e-6, rel=0.01)
