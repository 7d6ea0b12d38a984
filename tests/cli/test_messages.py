"""Messages a user reads: --set mistakes, file names, the version, the demo's promises, the limits."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from optisim import __version__
from optisim.cli._checks import ALLOW_LARGE, LIMITS
from optisim.config import CameraConfig

from refusal import assert_refused  # noqa: F401  (fixture)

REPO = Path(__file__).resolve().parents[2]
README = (REPO / "README.md").read_text()


def test_version(cli):
    result = cli("--version")
    assert result.code == 0 and result.out.strip() == f"optisim {__version__}"


def test_a_set_mistake_names_set_not_the_recipe(assert_refused, tmp_path):
    line = assert_refused("dataset", "build", "quick", "--set", "samples=-1", "--out", tmp_path / "d",
                   fragments=("--set 'samples=-1'", "at least 1"))
    assert ".toml" not in line


@pytest.mark.parametrize("sets, fragments", [
    (["samples=1000000"], ("1000000 samples", "20000", "--allow-large")),
    (["samples=20000", "camera.sensor.width=1280", "camera.sensor.height=720"], ("1280 x 720", "GiB")),
])
def test_dataset_build_refuses_a_huge_recipe(assert_refused, tmp_path, sets, fragments):
    assert_refused("dataset", "build", "quick", *[a for s in sets for a in ("--set", s)], "--out", tmp_path / "d",
            fragments=fragments)


def test_a_mistake_in_the_recipe_file_names_the_file(assert_refused, tmp_path):
    recipe = tmp_path / "bad.toml"
    recipe.write_text((REPO / "train" / "quick.toml").read_text() + "\nepochs = -3\n"
                      if "epochs" not in (REPO / "train" / "quick.toml").read_text()
                      else re.sub(r"(?m)^epochs\s*=.*$", "epochs = -3", (REPO / "train" / "quick.toml").read_text()))
    assert_refused("train", recipe, "--data", tmp_path / "none", "--out", tmp_path / "run",
                   fragments=(str(recipe), "epochs"))
    assert_refused("train", "quick", "--set", "epochs=-1", "--data", tmp_path / "none", "--out", tmp_path / "run",
            fragments=("--set 'epochs=-1'",))


def test_the_example_in_the_set_error_is_a_valid_key(assert_refused, tmp_path):
    from optisim.cli.render import _section
    from optisim.factory.recipe import load_recipe

    line = assert_refused("render", "wall", "--set", "nokey", "--out", tmp_path / "f.exr", fragments=("--set",))
    render_key, dataset_key = re.findall(r"e\.g\. (\S+)=\S+ \(render\) or (\S+)=\S+ \(dataset build\)", line)[0]
    section, _, rest = render_key.partition(".")
    assert section == "camera"
    camera = _section(CameraConfig, [f"{rest}=0.75"], "camera", {"preset": "small"})
    assert camera.lens.focus_distance == 0.75
    assert load_recipe("quick", [f"{dataset_key}=64"]).samples == 64


def test_demo_help_and_readme_agree_on_the_time(cli):
    result = cli("demo", "--help")
    helped = re.search(r"About (\d+) minutes", " ".join(result.out.split())).group(1)
    promised = re.search(r"about (\d+) minutes on 2\s+CPU cores", README).group(1)
    assert helped == promised


def test_readme_limits_table_lists_every_limit_and_its_flag():
    table = README[README.index("## Limits"):]
    table = table[:table.index("\n## ", 5)]
    assert ALLOW_LARGE in table
    for limit in LIMITS.values():
        value = limit.default
        shown = f"{value / 2**30:g} GiB" if limit.unit == "bytes" else f"{value:,.0f}".replace(",", " ")
        assert shown in table, f"{limit.what}: {shown} not in the README's Limits table"
    from optisim.apertures.svg import MAX_SVG_SEGMENTS, MAX_SVG_SHAPES
    from optisim.apertures.svg_path import MAX_CURVE_SEGMENTS

    for value in (MAX_SVG_SHAPES, MAX_SVG_SEGMENTS, MAX_CURVE_SEGMENTS):
        assert f"{value:,.0f}".replace(",", " ") in table


@pytest.mark.parametrize("args", [["psf-bank", "--out", "x", "--seed", "-1"], ["render", "wall", "--spp", "0"],
                                  ["event-frames", "x.h5", "--out", "y", "--bins", "0"],
                                  ["dataset", "build", "quick", "--out", "x", "--workers", "0"]])
def test_usage_errors_are_one_line_with_exit_2(assert_refused, args):
    assert_refused(*args, fragments=(args[-2],))


def test_the_tour_runs_top_to_bottom_without_refusals():
    """No two tour commands write the same output, and nothing is written inside a folder
    that --overwrite replaces as a whole (train and dataset build write in place instead)."""
    tour = README[README.index("## A tour"):]
    block = tour[tour.index("```bash") + 7:tour.index("```", tour.index("```bash") + 7)]
    outs = {}
    for line in block.splitlines():
        if line.startswith("optisim") and (m := re.search(r"--(?:out|onnx) (\S+)", line)):
            outs[m.group(1).rstrip("/")] = line.split()[1]
    assert len(outs) == len([line for line in block.splitlines() if re.search(r"--(?:out|onnx) ", line)]) > 10
    replaced_whole = [o for o, verb in outs.items() if not Path(o).suffix and verb not in ("train", "dataset")]
    for folder in replaced_whole:
        assert not [o for o in outs if o.startswith(folder + "/")], folder
