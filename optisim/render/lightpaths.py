"""Sharp images light-traced along a fixed, quasi-random set of light paths.

A pinhole image of the projected dots (the sharp image the layered renderer and the
convolution bank code) is what Mitsuba's particle tracer (``ptracer``) estimates: light
paths leave the projector in proportion to its texture, meet the scene, and are
connected to the pinhole through a shadow ray, each splatted into the pixel it lands
in. :class:`LightPaths` evaluates exactly that estimator with Mitsuba's own parts (the
projector's ``sample_ray``, the scene's intersections and shadow rays, the BSDF's
``eval`` and the sensor's ``sample_direction``), with two differences:

* the paths' texture samples are a scrambled Sobol set instead of independent random
  numbers: the dots are covered evenly, and the image's error at equal paths is a
  sixth to a twentieth of the particle tracer's (the sharp frames of the box benchmark
  at 1 to 16 paths per pixel; ``tests/render/test_lightpaths.py``);
* the projector-side half of every path (emission and first hit) is traced once and
  kept while the projector and its texture stand still, as they do on the servo rig;
  a frame only connects the kept hits to the moved camera.

The paths are the same in every frame (one scramble per seed), so their error rides
with the dots instead of flickering, as with a fixed ``ptracer`` seed. One bounce only
(``max_depth = 2``) and the projector as the only light: elsewhere
:class:`~optisim.render.frame.FrameRenderer` uses Mitsuba's particle tracer.
"""

from __future__ import annotations

import numpy as np


def sobol_points(count: int, seed: int) -> np.ndarray:
    """(2, N) scrambled Sobol points in [0, 1)^2, N = ``count`` rounded to the nearest power
    of two (Sobol sets are balanced at powers of two)."""
    from scipy.stats import qmc

    m = max(0, int(np.rint(np.log2(max(count, 1)))))
    points = qmc.Sobol(2, scramble=True, seed=np.random.default_rng([seed, 0x5B1]).integers(2**32)).random_base2(m)
    return np.ascontiguousarray(points.T, dtype=np.float32)


#: Paths traced in one launch; the projector's halves of at most this many are kept
#: between frames (some 180 bytes each), more are traced again in every frame.
CHUNK = 2**22


class LightPaths:
    """A fixed set of light paths from the scene's projector, splatted into a pinhole image.

    Args:
        scene: a loaded Mitsuba scene whose only emitter is the projector.
        sensor: its pinhole sensor (``sample_direction`` maps a point to the film).
        width, height: film size in pixels.
        paths_per_pixel: light paths per film pixel (all of them start at the projector).
        seed: scramble of the Sobol set (the same paths for every frame of one seed).
    """

    def __init__(self, scene, sensor, width: int, height: int, paths_per_pixel: int, seed: int) -> None:
        self.scene, self.sensor = scene, sensor
        self.width, self.height = width, height
        self.requested, self.seed = paths_per_pixel * width * height, seed
        self._samples: np.ndarray | None = None
        self._hits: list | None = None

    @property
    def count(self) -> int:
        """Light paths per image."""
        return self.samples.shape[1]

    @property
    def samples(self) -> np.ndarray:
        """(2, N) the paths' texture samples (drawn at first use: cheap to construct)."""
        if self._samples is None:
            self._samples = sobol_points(self.requested, self.seed)
        return self._samples

    def forget(self) -> None:
        """The projector moved or its texture changed: trace from it again at the next image."""
        self._hits = None

    def _emit(self, u: np.ndarray):
        import drjit as dr
        import mitsuba as mi

        emitter = self.scene.emitters()[0]
        sample = mi.Point2f(mi.Float(u[0]), mi.Float(u[1]))
        ray, weight = emitter.sample_ray(mi.Float(0.0), mi.Float(0.5), mi.Point2f(0.5), sample)
        si = self.scene.ray_intersect(ray)
        dr.eval(si, weight)
        return si, weight

    def _connect(self, si, weight) -> tuple[np.ndarray, np.ndarray]:
        """Film position (2, N) and contribution (N,) of each path from the sensor's pose."""
        import drjit as dr
        import mitsuba as mi

        active = si.is_valid()
        ds, importance = self.sensor.sample_direction(si, mi.Point2f(0.5), active)
        active &= ds.pdf > 0
        active &= ~self.scene.ray_test(si.spawn_ray_to(ds.p), active)
        bsdf = si.bsdf().eval(mi.BSDFContext(mi.TransportMode.Importance), si, si.to_local(ds.d), active)
        contribution = dr.select(active, weight * bsdf * importance, 0.0)
        return np.array(ds.uv, dtype=np.float64).reshape(2, -1), np.array(contribution[0], dtype=np.float64).reshape(-1)

    def image(self) -> np.ndarray:
        """The (H, W) float64 pinhole image from the sensor's current pose."""
        chunks = [self.samples[:, i:i + CHUNK] for i in range(0, self.count, CHUNK)]
        keep = len(chunks) == 1
        if keep and self._hits is None:
            self._hits = [self._emit(chunks[0])]
        pixels = self.width * self.height
        image = np.zeros(pixels)
        for k, u in enumerate(chunks):
            uv, value = self._connect(*(self._hits[k] if keep else self._emit(u)))
            x, y = np.floor(uv[0]).astype(np.int64), np.floor(uv[1]).astype(np.int64)
            # the texture's sampler returns no weight (NaN) for a handful of samples on empty texels
            inside = np.isfinite(value) & (value != 0) & (x >= 0) & (x < self.width) & (y >= 0) & (y < self.height)
            image += np.bincount(y[inside] * self.width + x[inside], weights=value[inside], minlength=pixels)
        # the particle tracer's normalisation: every pixel's share of all paths
        return image.reshape(self.height, self.width) * (pixels / self.count)
