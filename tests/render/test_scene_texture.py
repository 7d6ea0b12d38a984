"""Procedural rock-and-moss albedo: documented reflectance ranges, moss cover, seeds,
seamless tiling and a physical feature size."""

from __future__ import annotations

import numpy as np
import pytest

from optisim.errors import ConfigError
from optisim.render.scene import TextureConfig, texture_image
from optisim.render.scene.texture import texture_shape


def mean_gradient(img: np.ndarray) -> float:
    return float(np.abs(np.diff(img, axis=1)).mean())


def test_texture_stays_within_the_documented_albedo_range():
    spec = TextureConfig(seed=4)
    img = texture_image(spec, (200, 300), extent=(1.5, 1.0))
    assert img.shape == (200, 300) and img.dtype == np.float32
    assert spec.albedo_range == (0.2, 0.6)
    assert img.min() >= 0.2 and img.max() <= 0.6
    assert img.std() > 0.05  # textured, not flat
    rock = img[img < 0.35]
    assert rock.size and rock.min() >= 0.2  # rock pixels stay grey and dull


@pytest.mark.parametrize("fraction", [0.1, 0.3, 0.6])
def test_moss_covers_the_requested_fraction(fraction):
    spec = TextureConfig(seed=2, moss_fraction=fraction)
    img = texture_image(spec, 256)
    # Rock is at most 0.35, moss at least 0.4: the midpoint separates them (edges blend).
    assert (img > 0.375).mean() == pytest.approx(fraction, abs=0.02)


def test_all_rock_and_all_moss_use_their_own_ranges():
    rock = texture_image(TextureConfig(seed=1, moss_fraction=0.0), 128)
    moss = texture_image(TextureConfig(seed=1, moss_fraction=1.0), 128)
    assert 0.2 <= rock.min() and rock.max() <= 0.35
    assert 0.4 <= moss.min() and moss.max() <= 0.6
    custom = texture_image(TextureConfig(rock_albedo=(0.05, 0.1), moss_albedo=(0.7, 0.9)), 128)
    assert custom.min() >= 0.05 and custom.max() <= 0.9 and custom.max() > 0.7


def test_texture_is_seeded():
    a = texture_image(TextureConfig(seed=11), 128)
    np.testing.assert_array_equal(a, texture_image(TextureConfig(seed=11), 128))
    b = texture_image(TextureConfig(seed=12), 128)
    assert abs(np.corrcoef(a.ravel(), b.ravel())[0, 1]) < 0.3


def test_texture_tiles_seamlessly():
    img = texture_image(TextureConfig(seed=5), (128, 192), extent=(1.2, 0.8))
    # The jump across the wrap-around seam is no bigger than between neighbours.
    seam_x = np.abs(img[:, 0] - img[:, -1]).mean()
    seam_y = np.abs(img[0, :] - img[-1, :]).mean()
    neighbour = mean_gradient(img)
    assert seam_x < 2 * neighbour and seam_y < 2 * neighbour
    # An unrelated column is much further off: the test can tell.
    assert np.abs(img[:, 0] - img[:, 96]).mean() > 4 * neighbour


def test_feature_size_follows_scale():
    # Same image, features twice as large: gradients per pixel about halve.
    fine = texture_image(TextureConfig(seed=3, scale=0.1), 256)
    coarse = texture_image(TextureConfig(seed=3, scale=0.2), 256)
    assert 1.5 < mean_gradient(fine) / mean_gradient(coarse) < 2.7


def test_texture_is_a_function_of_position_not_resolution():
    low = texture_image(TextureConfig(seed=8, scale=0.25), 128)
    high = texture_image(TextureConfig(seed=8, scale=0.25), 256)
    pooled = high.reshape(128, 2, 128, 2).mean(axis=(1, 3))
    assert np.corrcoef(low.ravel(), pooled.ravel())[0, 1] > 0.9


def test_texture_shape_resolves_the_finest_features():
    spec = TextureConfig(scale=0.1)
    h, w = texture_shape(spec, (1.0, 0.5))
    assert (h, w) == (160, 320)  # 32 texels per 0.1 m feature
    assert max(texture_shape(spec, (100.0, 100.0))) == 2048  # capped


@pytest.mark.parametrize(
    ("kwargs", "key"),
    [({"scale": -1.0}, "scale"), ({"rock_albedo": (0.4, 0.2)}, "rock_albedo"),
     ({"moss_albedo": (0.5, 1.2)}, "moss_albedo"), ({"moss_fraction": 1.5}, "moss_fraction")],
)
def test_bad_texture_configs_name_the_key(kwargs, key):
    with pytest.raises(ConfigError, match=f"^{key}:"):
        TextureConfig(**kwargs)
