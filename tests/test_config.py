"""Typed configs: defaults of the design, presets, and strict TOML checking."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from optisim.config import (
    CameraConfig,
    LensConfig,
    SensorConfig,
    apply_overrides,
    from_dict,
    load_toml,
    parse_override,
    to_dict,
)
from optisim.errors import ConfigError, OptisimError


def test_defaults_are_the_papers_camera():
    cam = CameraConfig()
    assert cam.lens.focal_length == 0.016
    assert cam.lens.mask_diameter == 0.009
    assert cam.lens.focus_distance == 0.5
    assert (cam.sensor.width, cam.sensor.height, cam.sensor.pixel_pitch) == (1280, 720, 4.86e-6)
    assert cam.wavelength == 850e-9
    assert cam.lens.f_number == pytest.approx(16 / 9)


def test_small_preset_keeps_the_field_of_view():
    full, small = CameraConfig.preset("full"), CameraConfig.preset("small")
    assert (small.sensor.width, small.sensor.height) == (320, 180)
    for a, b in zip(full.field_of_view, small.field_of_view):
        assert a == pytest.approx(b, rel=1e-12)
    # and the field of view is the thin-lens one: 2 atan(w / 2v)
    v = full.lens.sensor_distance
    assert full.field_of_view[0] == pytest.approx(2 * math.atan(1280 * 4.86e-6 / (2 * v)))


def test_toml_round_trip_through_dicts(tmp_path):
    path = tmp_path / "cam.toml"
    path.write_text('preset = "small"\nwavelength = 8.5e-7\n[lens]\nfocus_distance = 0.75\n[sensor]\nwidth = 160\n')
    cam = CameraConfig.from_dict(load_toml(path))
    assert cam.lens.focus_distance == 0.75
    assert cam.sensor.width == 160 and cam.sensor.pixel_pitch == 19.44e-6
    assert from_dict(CameraConfig, to_dict(cam)) == cam


@pytest.mark.parametrize(
    "table, key",
    [
        ({"lens": {"focus_distance": 0.016}}, "lens.focus_distance"),
        ({"lens": {"focal_lenght": 0.02}}, "lens.focal_lenght"),
        ({"sensor": {"pixel_pitch": 0.0}}, "sensor.pixel_pitch"),
        ({"sensor": {"pixel_pitch": -1e-6}}, "sensor.pixel_pitch"),
        ({"sensor": {"width": 12.5}}, "sensor.width"),
        ({"sensor": {"width": True}}, "sensor.width"),
        ({"lens": {"focal_length": "16mm"}}, "lens.focal_length"),
        ({"lens": 3}, "lens"),
        ({"preset": "huge"}, "preset"),
        ({"colour": 1}, "colour"),
    ],
)
def test_bad_values_are_refused_naming_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        CameraConfig.from_dict(table)
    assert str(err.value).startswith(f"{key}:"), str(err.value)


def test_focus_must_exceed_focal_length():
    with pytest.raises(ConfigError, match="focus_distance"):
        LensConfig(focal_length=0.05, focus_distance=0.04)
    with pytest.raises(ConfigError, match="width"):
        SensorConfig(width=0)


def test_overrides_parse_toml_values_and_bare_words():
    assert parse_override("lens.focus_distance=0.25") == (["lens", "focus_distance"], 0.25)
    assert parse_override("aperture=w") == (["aperture"], "w")
    assert parse_override("depths=[1, 2]") == (["depths"], [1, 2])
    data = apply_overrides({"lens": {"focal_length": 0.016}}, ["lens.focus_distance=0.75", "seed=3"])
    assert data == {"lens": {"focal_length": 0.016, "focus_distance": 0.75}, "seed": 3}
    with pytest.raises(OptisimError, match="key=value"):
        parse_override("no-equals-sign")


def test_load_toml_errors_are_one_line(tmp_path):
    with pytest.raises(OptisimError, match="no such file"):
        load_toml(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("a = = 1\n")
    with pytest.raises(OptisimError, match="invalid TOML"):
        load_toml(bad)


def test_library_files_resolve_names_and_paths(tmp_path):
    from optisim.config import library_file

    folder = tmp_path / "lib"
    folder.mkdir()
    (folder / "wall.toml").write_text("")
    assert library_file("wall", folder, "scene") == folder / "wall.toml"
    assert library_file(tmp_path / "x.toml", folder, "scene") == tmp_path / "x.toml"
    with pytest.raises(OptisimError, match="not a built-in scene \\(wall\\)"):
        library_file("hall", folder, "scene")


def test_a_folder_named_like_a_library_file_does_not_hide_it(tmp_path, monkeypatch):
    """`dataset build clutter_eval --out clutter` makes a folder `clutter` in the working
    directory; the recipe's scene `clutter` is still the built-in one. A file of that
    name is taken as the path it is."""
    from optisim.config import library_file

    folder = tmp_path / "lib"
    folder.mkdir()
    (folder / "clutter.toml").write_text("")
    monkeypatch.chdir(tmp_path)
    (tmp_path / "clutter").mkdir()
    assert library_file("clutter", folder, "scene") == folder / "clutter.toml"
    (tmp_path / "plain").write_text("")
    assert library_file("plain", folder, "scene") == Path("plain")


def test_tagged_tables_name_the_tag():
    from optisim.config import pop_tag

    cls, rest = pop_tag({"kind": "b", "x": 1}, "kind", {"a": int, "b": float}, "motion.", "motion")
    assert cls is float and rest == {"x": 1}
    with pytest.raises(ConfigError, match="motion.kind: must be one of 'a', 'b' \\(missing\\)"):
        pop_tag({}, "kind", {"a": int, "b": float}, "motion.", "motion")
    with pytest.raises(ConfigError, match="got 'c'"):
        pop_tag({"kind": "c"}, "kind", {"a": int}, "", "motion")
