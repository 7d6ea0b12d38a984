"""The recipe library: every recipe loads, and every field is documented."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from conftest import REPO
from optisim.factory.recipe import BankConfig, Recipe, load_recipe

RECIPES = ["planar_wall", "clutter_eval", "box_obstacle_eval", "quick"]


@pytest.mark.parametrize("name", RECIPES)
def test_builtin_recipes_load(name):
    recipe = load_recipe(name)
    assert recipe.name == name
    assert recipe.aperture == "w" and recipe.camera.lens.focus_distance == 0.5
    assert recipe.sequence.window == 0.05


def test_box_benchmark_sweeps_half_a_metre_to_two_and_a_half():
    recipe = load_recipe("box_obstacle_eval")
    assert recipe.kind == "rendered"
    assert recipe.scenes.distances[0] == 0.5 and recipe.scenes.distances[-1] == 2.5
    assert recipe.samples % len(recipe.scenes.distances) == 0


def test_bank_depths_are_even_in_inverse_depth():
    depths = BankConfig(depth_min=0.5, depth_max=3.0, depth_count=6).depths
    assert depths[0] == pytest.approx(0.5) and depths[-1] == pytest.approx(3.0)
    assert np.allclose(np.diff(1 / depths), np.diff(1 / depths)[0])


def test_the_training_banks_depths_and_the_layered_layers_are_a_fraction_of_a_pixel_of_blur_apart():
    """Eq. 1: the blur diameter is K (1/Z_f - 1/Z). A composed layer is imaged from one of
    the two bank depths around it and a rendered surface from its layer's centre, so
    each step is a depth error the network learns or is tested on: beyond 2 m on the
    small camera a blur step of 0.5 px is 20-30 cm. Both steps stay at most 0.2 px."""
    from optisim.factory.observe import camera_for
    from optisim.render.frame import RenderConfig
    from optisim.render.layered import blur_per_inverse_depth

    recipe = load_recipe("planar_wall")
    k = blur_per_inverse_depth(camera_for(recipe))
    steps = k * np.abs(np.diff(1.0 / recipe.bank.depths))
    assert steps.max() <= 0.2
    assert RenderConfig().layer_step <= 0.2
    for name in ("box_obstacle_eval", "clutter_eval", "edges_eval"):
        assert load_recipe(name).render.layer_step <= 0.2


def test_the_training_banks_albedos_cover_every_rendered_evaluation_surface():
    """Events depend on the dots' brightness: a bank whose walls are all brighter than the
    bare rock of the rendered scenes trains a network on counts it never meets there."""
    from optisim.render.scene import load_scene

    lo, hi = load_recipe("planar_wall").bank.albedo
    for name in ("box_obstacle_eval", "clutter_eval", "edges_eval"):
        recipe = load_recipe(name)
        scene = load_scene(recipe.scenes.scene, list(recipe.scenes.overrides))
        for obj in scene.all_objects.values():
            a, b = obj.texture.albedo_range if obj.texture is not None else (obj.reflectance, obj.reflectance)
            assert lo <= a and b <= hi, (name, obj, (lo, hi))


def test_the_training_banks_brightness_tells_little_of_depth():
    """Far dots are dimmer (1/Z^2): over a narrow albedo range brightness predicts depth,
    and a network trained there reads a dark surface as far and a bright one as near.
    The bank's albedo ratio must cover the dots' dimming across the central half of the
    layouts' depths, and reach beyond the textures' own range (0.2-0.6) on both sides."""
    recipe = load_recipe("planar_wall")
    lo, hi = recipe.bank.albedo
    near, far = recipe.layout.depth_min, recipe.layout.depth_max
    quarter = (far - near) / 4
    assert hi / lo >= ((far - quarter) / (near + quarter)) ** 2
    assert lo < 0.2 and hi > 0.6


def test_the_training_layouts_put_a_third_of_their_pixels_near_a_depth_edge():
    """A network learns to place a silhouette from the pixels near one. Layouts of a few
    large shapes put 17 % of their pixels within 8 px of a depth edge, against 46 % in
    the rendered clutter; the recipe's many smaller shapes put about 31 % there."""
    from optisim.factory.compose import draw_layout
    from optisim.train.metrics import edge_distance

    recipe = load_recipe("planar_wall")
    rng = np.random.default_rng(0)
    near = lit = 0
    for _ in range(48):
        depth = draw_layout(rng, 180, 320, recipe.layout)
        distance = edge_distance(depth, depth > 0)
        near += int((distance[depth > 0] < 8).sum())
        lit += int((depth > 0).sum())
    assert near / lit >= 0.27


def test_overrides_reach_nested_fields():
    recipe = load_recipe("quick", ["camera.lens.focus_distance=0.75", "bank.phases=2", "events.preset=clean"])
    assert recipe.camera.lens.focus_distance == 0.75 and recipe.bank.phases == 2
    assert recipe.events.threshold_sigma == 0.0


def all_fields(cls, seen=None):
    seen = set() if seen is None else seen
    for f in dataclasses.fields(cls):
        if f.init:
            seen.add(f.name)
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        if dataclasses.is_dataclass(default) and type(default) not in seen:
            all_fields(type(default), seen)
    return seen


def test_every_recipe_field_is_documented_in_the_readme():
    readme = (REPO / "dataset" / "README.md").read_text()
    missing = [name for name in sorted(all_fields(Recipe)) if f"`{name}`" not in readme]
    assert not missing, f"dataset/README.md does not document: {missing}"


def readme_default(value) -> str:
    """A default as the field tables of dataset/README.md write it."""
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, tuple):
        return "[" + ", ".join(readme_default(v) for v in value) + "]"
    return repr(value)


def test_readme_defaults_are_the_dataclass_defaults():
    from optisim.factory.recipe import AugmentConfig, LayoutConfig, ScenesConfig

    readme = (REPO / "dataset" / "README.md").read_text()
    stale = []
    for cls in (BankConfig, LayoutConfig, AugmentConfig, ScenesConfig):
        for f in dataclasses.fields(cls):
            if f"| `{f.name}` | `{readme_default(f.default)}` |" not in readme:
                stale.append(f"{cls.__name__}.{f.name}")
    assert not stale, f"dataset/README.md shows other defaults for: {stale}"


def test_a_key_the_recipe_no_longer_has_is_named_in_the_error(tmp_path):
    from optisim.errors import ConfigError

    old = (REPO / "dataset" / "quick.toml").read_text().replace("[bank]\n", "[bank]\npsf_spp = 32\n")
    path = tmp_path / "old.toml"
    path.write_text(old)
    with pytest.raises(ConfigError, match=r"old\.toml: bank\.psf_spp: unknown key \(expected one of: .*sharp_spp"):
        load_recipe(path)
    with pytest.raises(ConfigError, match=r"quick\.toml: bank\.psf_spp: unknown key"):
        load_recipe("quick", ["bank.psf_spp=32"])
