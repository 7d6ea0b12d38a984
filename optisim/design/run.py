"""Running the aperture benchmark: one configuration (aperture x focus distance) at a time.

For each configuration, :func:`run_config` computes

1. the PSFs across depth (the analytic model of :func:`optisim.render.psf.analytic_psf`
   at the full sensor's pitch, with diffraction) and from them the analytic criteria of
   :mod:`.criteria`;
2. printability and light throughput of the mask;
3. the learned error: a composed planar-wall dataset for this configuration, the
   network trained on it with ``seeds`` training seeds, and the error of every seed on
   every sample of the box benchmark rendered end to end (``errors[seed, sample]``,
   for the intervals and paired tests of :mod:`.stats`), and on every sample of the
   settings' further scenes (clutter, edges) likewise. The benchmark's scenes are the
   same for every configuration (one recipe, one seed each), so configurations pair
   sample by sample.

Results are cached per configuration in ``OUT/configs/<aperture>_zf<focus>/``, each in
``result-<hash>.json`` named by the hash of everything it depends on: a rerun computes only
what changed, takes up the training runs and datasets already there that still fit, and
leaves the results of other settings (fewer seeds, ``--quick`` after ``--medium``) as they
were.
Configurations run in parallel through the factory's executors (one per worker; the
stages inside a configuration run in that worker).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import CameraConfig, to_dict
from ..errors import OptisimError
from ..io import atomic_path, held, read_json, stable_hash, write_json
from . import criteria


#: Layouts of the CPU-sized training sets: a hundred samples are spent on the box
#: benchmark's own depths (to 2.8 m) and mostly near, where the blur changes fastest;
#: planar_wall's layouts (to 3.3 m, uniform in metres) suit its 2000 samples. Measured:
#: the quick benchmark's L1 43-69 cm with those, 29-45 cm with these (README).
#: Their shapes are planar_wall's former few large ones (1-6, 0.1-0.9 of the height), with
#: which the small runs' figures (README) were measured; the many smaller shapes of the
#: recipe were measured with its 2000 samples only.
FEW_LARGE_SHAPES = ("layout.shapes_min=1", "layout.shapes_max=6", "layout.size_min=0.1", "layout.size_max=0.9")
SMALL_SET_LAYOUTS = ("layout.depth_max=2.8", 'layout.depth_prior="inverse"', *FEW_LARGE_SHAPES)


@dataclasses.dataclass(frozen=True)
class BenchScene:
    """A further rendered benchmark every trained network is evaluated on, beside the box."""

    recipe: str
    """Dataset recipe of rendered samples (aperture and focus are set per configuration)."""
    sets: tuple[str, ...] = ()
    """Overrides of the recipe."""


#: The zero-shot evaluation sets beyond the box: random clutter and the edges arrangement.
ZERO_SHOT_SCENES = (BenchScene("clutter_eval"), BenchScene("edges_eval"))


@dataclasses.dataclass(frozen=True)
class BenchSettings:
    """What the benchmark computes for every configuration."""

    depths: tuple[float, ...] = tuple(np.round(np.arange(0.3, 2.51, 0.1), 3))
    """Depths of the PSFs behind the analytic criteria, metres."""
    psf_size: int = 129
    """PSF patch side, pixels of the full-size sensor (4.86 um)."""
    noise: float = 0.01
    """Sensor noise relative to the image, for the KL and Wiener criteria."""
    learned: bool = True
    """Train and evaluate a network per configuration (the expensive part)."""
    train_recipe: str = "planar_wall"
    """Dataset recipe of the training set (aperture and focus are set per configuration)."""
    train_sets: tuple[str, ...] = ("augment.flip_horizontal=0.0",)
    """Overrides of the training recipe; flips off, since they are not valid for every mask."""
    train_config: str = "nightsight"
    """Training recipe (train/<name>.toml or a file)."""
    train_config_sets: tuple[str, ...] = ()
    """Overrides of the training recipe."""
    eval_recipe: str = "box_obstacle_eval"
    """Rendered benchmark recipe."""
    eval_sets: tuple[str, ...] = ()
    """Overrides of the benchmark recipe."""
    scenes: tuple[BenchScene, ...] = ZERO_SHOT_SCENES
    """Further rendered benchmarks, each reported with its own intervals and paired tests
    (the ranking is the box's, the paper's benchmark)."""
    seeds: int = 3
    """Training seeds per configuration (weights and sample order): the spread they
    cause is part of every interval."""
    camera: CameraConfig = dataclasses.field(default_factory=lambda: CameraConfig.preset("full"))
    """Camera of the PSFs, its focus set per configuration (``--camera``, e.g. a calibrated one);
    its lens goes to the learned part's recipes too, which keep their 320 x 180 sensor."""
    learned_sensor: str = "small"
    """The learned part's 320 x 180 pixels: ``small``, the camera's field of view at 4x its
    pitch (the full sensor binned: a PSF's cells merge, 0.9 px for a 13 x 13 grid at 2.5 m),
    or ``crop``, its centre at the camera's own pitch (the PSF as the real sensor samples
    it, a quarter of the field of view; a medium configuration took 5-9x as long). Masks rank
    differently on the two (README, "At the sensor's own pitch")."""

    def training_passes(self) -> int:
        """Training samples one configuration's networks see (seeds x samples x epochs): what
        the learned part's cost grows with, for the CLI's limit. Zero without it."""
        if not self.learned:
            return 0
        from ..factory.recipe import load_recipe
        from ..train.config import load_train_config

        samples = load_recipe(self.train_recipe, list(self.train_sets)).samples
        return self.seeds * samples * load_train_config(self.train_config, list(self.train_config_sets)).epochs

    def with_scene_samples(self, samples: int) -> BenchSettings:
        """Every further scene set with ``samples`` scenes (``--scene-samples``). Scene i is
        seeded by its index alone, so a larger set holds the smaller one and adds new scenes."""
        return dataclasses.replace(self, scenes=tuple(
            dataclasses.replace(s, sets=(*s.sets, f"samples={samples}")) for s in self.scenes))

    @classmethod
    def quick(cls) -> BenchSettings:
        """A CPU-sized run: 18 configurations in about 15 minutes on 2 cores (README)."""
        return cls(depths=tuple(np.round(np.arange(0.3, 2.51, 0.2), 3)), psf_size=129, seeds=2,
                   train_sets=("augment.flip_horizontal=0.0", "samples=96", "shard_size=16", "bank.depth_count=10",
                               "bank.phases=2", *SMALL_SET_LAYOUTS),
                   train_config="quick", train_config_sets=("epochs=8",),
                   eval_sets=("samples=5", "shard_size=5", "scenes.distances=[0.5,1.0,1.5,2.0,2.5]"), scenes=())

    @classmethod
    def medium(cls) -> BenchSettings:
        """The CPU settings that tell masks apart at one focus distance: four times the
        quick training set, a denser bank, 12 epochs, and the whole rendered sets (the box
        at every distance in both motion phases, every clutter and edges scene: rendering
        them costs under a minute per configuration, and halves of them widened the
        intervals by 16-49 %, README); the six masks at one focus in 12.4 minutes on
        2 cores (README)."""
        quick = cls.quick()
        return dataclasses.replace(
            quick, train_sets=("augment.flip_horizontal=0.0", "samples=400", "shard_size=50", "bank.depth_count=24",
                               "bank.phases=4", *SMALL_SET_LAYOUTS),
            train_config_sets=("epochs=12",), eval_sets=(), scenes=ZERO_SHOT_SCENES)

    @classmethod
    def tiny(cls) -> BenchSettings:
        """The smallest settings that exercise every stage (for tests and CI)."""
        return cls(depths=(0.4, 0.8, 1.6), psf_size=65, seeds=2,
                   train_sets=("augment.flip_horizontal=0.0", "samples=8", "shard_size=8", "bank.depth_count=3",
                               "bank.phases=1", "bank.sharp_spp=2", *SMALL_SET_LAYOUTS),
                   train_config="quick", train_config_sets=("epochs=1", "bn_batches=1"),
                   eval_sets=("samples=2", "shard_size=2", "scenes.distances=[0.8,1.6]"),
                   scenes=(BenchScene("clutter_eval", ("samples=2", "shard_size=2")),))


def config_name(aperture, focus: float) -> str:
    """A configuration's folder: the aperture's name (for a file, with the start of its
    sha256, so two masks of one name, such as every design's ``mask.svg``, never share a
    folder) and Z_f."""
    return f"{unique_name(aperture)}_zf{focus:.2f}"


def unique_name(aperture) -> str:
    """A built-in's name, or a file's stem and the start of its sha256."""
    from ..apertures import BUILTIN_APERTURES, aperture_dir

    builtin = aperture.name in BUILTIN_APERTURES and Path(aperture.source).parent == aperture_dir()
    return aperture.name if builtin else f"{aperture.name}-{aperture.sha256[:8]}"


#: What a cached result holds; a result of another format is computed again (2: the
#: datasets' folders, named by their recipes; 3: the runs' and evaluations' folders too).
RESULT_FORMAT = 3


def config_key(settings: BenchSettings, aperture, focus: float) -> str:
    from ..render.psf import PSF_MODEL

    return stable_hash({"settings": to_dict(settings), "aperture_sha256": aperture.sha256, "focus": focus,
                        "psf_model": PSF_MODEL, "version": __version__, "format": RESULT_FORMAT})


def psfs_and_criteria(settings: BenchSettings, aperture, focus: float) -> tuple[np.ndarray, dict]:
    """PSFs at the settings' depths and every analytic criterion computed from them."""
    from .. import optics
    from ..render.psf import PSFSpec, analytic_psf, aperture_raster

    camera = settings.camera.with_focus(focus).with_mask_diameter(aperture.frame_diameter_mm * 1e-3)
    spec = PSFSpec(camera, size=settings.psf_size)
    depths = np.asarray(settings.depths, dtype=np.float64)
    mask = aperture_raster(aperture, spec, depths)
    psfs = np.stack([analytic_psf(mask, spec, d) for d in depths])
    lens, pitch = camera.lens, camera.sensor.pixel_pitch
    sizes = np.array([criteria.blur_size(p) for p in psfs])
    pairs = [criteria.discriminability(a, b, settings.noise) for a, b in zip(psfs[:-1], psfs[1:])]
    wiener = [criteria.wiener_error(p, settings.noise) for p in psfs]
    beyond = depths > focus
    result = {
        "depths_m": depths.tolist(),
        "blur_size_px": sizes.tolist(),
        "sensitivity_px_per_m": criteria.blur_sensitivity_measured(depths, sizes).tolist(),
        "eq1_blur_px": optics.blur_diameter_px(depths, lens.focal_length, lens.f_number, focus, pitch).tolist(),
        "eq7_px_per_m": (optics.blur_sensitivity(depths, lens.focal_length, lens.f_number, focus) / pitch).tolist(),
        "discriminability": pairs,
        "discriminability_mean": float(np.mean([p for p, b in zip(pairs, beyond[1:]) if b] or pairs)),
        "wiener_error": wiener,
        "wiener_error_mean": float(np.mean(np.asarray(wiener)[beyond] if beyond.any() else wiener)),
        "mtf_zeros": [criteria.mtf_zeros(p).tolist() for p in psfs],
        "near_zero_fraction_mean": float(np.mean([criteria.near_zero_fraction(p) for p in psfs[beyond]]
                                                 if beyond.any() else [0.0])),
        "pixel_pitch_m": pitch,
    }
    return psfs, result


def dataset_folder(stem: str, recipe) -> str:
    """A dataset's folder in its configuration's: the stem and the start of the hash of its
    recipe but the aperture (the configuration's folder names that), so the datasets of
    other settings (``--quick`` and ``--medium``, a set grown or halved, another version's
    recipes) are built beside it in one ``--out`` rather than meeting it."""
    return f"{stem}-{stable_hash({**to_dict(recipe), 'aperture': None, 'version': __version__})[:8]}"


def run_folder(config, train: Path) -> str:
    """A training run's folder in its configuration's: the seed and the start of the hash of
    its training config and its data's folder, so the runs of other settings (``--quick``
    after ``--medium``) are kept beside each other and each is taken up when its settings
    come back, rather than one replacing the other at every switch."""
    return f"run_seed{config.seed}-{stable_hash({'config': to_dict(config), 'data': train.name})[:8]}"


def remove_partial_run(run_dir: Path) -> None:
    """Remove the training run an interrupted benchmark left in its work folder, so the
    seed trains afresh; anything else found there is refused, never removed."""
    from ..train.checkpoint import RUN, RUN_FORMAT

    if not run_dir.exists():
        return
    if run_dir.is_dir() and not run_dir.is_symlink() and not any(run_dir.iterdir()):
        run_dir.rmdir()  # stopped before its record was written
        return
    record = run_dir / RUN
    try:
        ours = run_dir.is_dir() and not run_dir.is_symlink() and read_json(record).get("format") == RUN_FORMAT
    except (OptisimError, AttributeError):
        ours = False
    if not ours:
        raise OptisimError(f"{run_dir}: is not a training run this benchmark wrote; move it away and run again")
    shutil.rmtree(run_dir)


def trained_run(config, data: Path, run_dir: Path, progress: bool) -> Path:
    """One seed's network: a run an earlier benchmark left in ``run_dir`` with this config on
    this data is taken up (a finished one as it is, an interrupted one resumed); anything
    else of ours there is removed and the seed trains afresh."""
    from ..train.loop import can_resume, train_model

    if can_resume(run_dir, config, data):
        return train_model(config, data, run_dir, resume=True, progress=progress)
    remove_partial_run(run_dir)
    return train_model(config, data, run_dir, progress=progress)


def errors_summary(errors: np.ndarray, metrics: dict) -> dict:
    """The L1 of ``errors[seed, sample]`` over the samples with a valid pixel, and the table
    itself (null where a sample has none: strict JSON has no NaN; the interval needs every
    configuration's seeds: the report adds it)."""
    from .stats import common_samples

    keep = common_samples({"": errors})
    l1 = float(errors[:, keep].mean()) if keep.any() else float("nan")
    table = [[e if math.isfinite(e) else None for e in row] for row in errors.tolist()]
    return {"l1_m": l1, "l1_pct_of_range": 100 * l1 / metrics["depth_range_m"], "errors_m": table,
            "baseline_l1_m": metrics["baseline_l1_m"]}


#: The learned part's sensors (``BenchSettings.learned_sensor``), in the report's words.
LEARNED_SENSORS = {"small": "the small camera (320 x 180, the field of view at 4x the pitch)",
                   "crop": "the centre 320 x 180 pixels of the camera at its own pitch"}


def learned_overrides(settings: BenchSettings, aperture_source: str, focus: float) -> list[str]:
    """What every recipe of the learned part takes from the configuration: the aperture,
    the focus, the camera's lens and, for ``crop``, its pixel pitch."""
    return [f"aperture={aperture_source!r}".replace("'", '"'), f"camera.lens.focus_distance={focus}",
            *camera_overrides(settings.camera, settings.learned_sensor)]


def camera_overrides(camera: CameraConfig, sensor: str) -> list[str]:
    """What a recipe of the learned part takes from ``camera``, for the benchmark and the
    design alike: the lens's focal length and mask scale and, for ``crop``, the pixel pitch
    (the recipes keep their 320 x 180 pixels)."""
    lens = camera.lens
    return [f"camera.lens.focal_length={lens.focal_length!r}", f"camera.lens.mask_scale={lens.mask_scale!r}",
            *sensor_overrides(sensor, camera.sensor.pixel_pitch)]


def sensor_overrides(sensor: str, pitch: float) -> list[str]:
    """A recipe's overrides for a learned sensor: none for ``small`` (the recipes' own), the
    camera's ``pitch`` for ``crop``; the one check of the name, for the benchmark and the
    design alike."""
    if sensor not in LEARNED_SENSORS:
        raise OptisimError(f"learned sensor {sensor!r}: one of {', '.join(LEARNED_SENSORS)}")
    return [f"camera.sensor.pixel_pitch={pitch!r}"] if sensor == "crop" else []


def learned_error(settings: BenchSettings, aperture_source: str, focus: float, work: Path, executor=None,
                  progress: bool = False) -> dict:
    """Train on composed planar-wall data of this configuration, once per training seed;
    the error of every seed on every sample of the rendered box benchmark, and of each of
    the settings' further scenes (``scenes``, by recipe name).

    Datasets are built by ``executor`` (this process when None). ``l1_m`` is the mean
    over seeds and samples (each sample weighs the same, whatever its box's size).
    """
    from ..factory.build import build_dataset
    from ..factory.executors import LocalExecutor
    from ..factory.recipe import load_recipe
    from ..train.config import load_train_config

    common = learned_overrides(settings, aperture_source, focus)
    quiet = {"progress": progress, "log": (print if progress else lambda s: None)}
    with (executor or LocalExecutor(1)) as pool:
        train_recipe = load_recipe(settings.train_recipe, [*common, *settings.train_sets])
        train = work / dataset_folder("train", train_recipe)
        build_dataset(train_recipe, train, pool, resume=True, **quiet)
        eval_recipe = load_recipe(settings.eval_recipe, [*common, *settings.eval_sets])
        box = work / dataset_folder("benchmark", eval_recipe)
        build_dataset(eval_recipe, box, pool, resume=True, **quiet)
        scene_dirs = {}  # by recipe name, in the settings' order
        for scene in settings.scenes:
            recipe = load_recipe(scene.recipe, [*common, *scene.sets])
            scene_dirs[recipe.name] = work / dataset_folder(f"scene_{recipe.name}", recipe)
            build_dataset(recipe, scene_dirs[recipe.name], pool, resume=True, **quiet)
    errors, tables, first, profiles, runs = [], [], None, [], []
    scene_errors: dict[str, list] = {name: [] for name in scene_dirs}
    scene_first: dict[str, dict] = {}
    scene_profiles: dict[str, list] = {name: [] for name in scene_dirs}
    for seed in range(settings.seeds):
        config = load_train_config(settings.train_config, [*settings.train_config_sets, f"seed={seed}"])
        run = trained_run(config, train, work / run_folder(config, train), progress)
        runs.append(run.name)
        # an evaluation's folder names its set and its run, so those of other settings are kept;
        # figures for the first seed only: the report shows one
        metrics = evaluation(run, box, work / f"eval_{box.name}_{run.name}", plots=seed == 0, progress=progress)
        first = first or metrics
        tables.append(metrics.get("by_object_distance") or [])
        profiles.append(metrics["by_depth"])
        errors.append(_sample_errors(metrics))
        for name, folder in scene_dirs.items():
            m = evaluation(run, folder, work / f"eval_{folder.name}_{run.name}", plots=False, progress=progress)
            scene_first.setdefault(name, m)
            scene_errors[name].append(_sample_errors(m))
            scene_profiles[name].append(m["by_depth"])
    by_distance = [{**row, "l1_m": float(np.mean([t[i]["l1_m"] for t in tables])),
                    "l1_by_seed_m": [t[i]["l1_m"] for t in tables]} for i, row in enumerate(tables[0])]
    return {**errors_summary(np.asarray(errors, dtype=np.float64), first), "seeds": settings.seeds,
            "datasets": {"train": train.name, "benchmark": box.name,
                         **{f"scene_{name}": folder.name for name, folder in scene_dirs.items()}},
            "runs": runs, "box_evaluation": f"eval_{box.name}_{runs[0]}",
            "by_object_distance": by_distance, "by_depth": depth_profile(profiles),
            "scenes": {name: {**errors_summary(np.asarray(scene_errors[name], dtype=np.float64), scene_first[name]),
                              "by_depth": depth_profile(scene_profiles[name])} for name in scene_dirs}}


def evaluation(run: Path, data: Path, out: Path, plots: bool, progress: bool) -> dict:
    """The evaluation of ``run`` on ``data`` in ``out``: the one already there when it was
    made of the same checkpoint and data (and holds the figures asked for), else a new one."""
    from ..factory.dataset import manifest_sha256
    from ..io import sha256_file
    from ..train.checkpoint import CHECKPOINT
    from ..train.evaluate import FIGURES, evaluate

    with contextlib.suppress(OptisimError, OSError):  # none there, or unreadable: evaluate afresh
        metrics = read_json(out / "metrics.json")
        if (metrics.get("checkpoint_sha256") == sha256_file(run / CHECKPOINT)
                and metrics.get("manifest_sha256") == manifest_sha256(data)
                and (not plots or all((out / name).is_file() for name in FIGURES))):
            return metrics
    return evaluate(run, data, out, plots=plots, progress=progress)


def depth_profile(per_seed: list[list[dict]]) -> list[dict]:
    """Where a scene's error lies: per bin of true depth, its pixels and the L1 over them
    (pixel-weighted, as the evaluation's ``by_depth``), the mean over seeds and each seed's,
    and the mean signed error (``bias_m``, negative where the networks read too near): an
    L1 that is all bias is the networks' prior, not their scatter. The scenes are the same
    for every seed, so the bins and their pixels are too. On the medium edges set, 70-71 % of
    the pixels are the back wall at 2.7 m, which every network reads too near (README,
    Results)."""
    return [{"depth_lo_m": row["depth_lo_m"], "depth_hi_m": row["depth_hi_m"], "pixels": row["pixels"],
             "l1_m": float(np.mean([seed[i]["l1_m"] for seed in per_seed])),
             "bias_m": float(np.mean([seed[i]["bias_m"] for seed in per_seed])),
             "l1_by_seed_m": [seed[i]["l1_m"] for seed in per_seed]} for i, row in enumerate(per_seed[0])]


def _sample_errors(metrics: dict) -> list[float]:
    return [np.nan if e is None else e for e in metrics["by_sample_l1_m"]]


def cache_files(work: Path, key: str) -> tuple[Path, Path]:
    """A configuration's result and PSFs under ``key``, in the configuration folder ``work``:
    the start of the key in their names, as the datasets' and runs' folders, so a run of
    other settings writes beside them rather than over them."""
    return work / f"result-{key[:8]}.json", work / f"psfs-{key[:8]}.npz"


#: The one result file of a configuration folder before results were named by their key:
#: taken up where its key matches (with the PSFs beside it), never written.
FORMER_FILES = ("result.json", "psfs.npz")


def cached_result(work: Path, key: str) -> tuple[dict, Path] | None:
    """The result an earlier run left in the configuration folder ``work`` under ``key``,
    and its PSFs' file; None where there is none."""
    for result_file, psfs_file in (cache_files(work, key), tuple(work / f for f in FORMER_FILES)):
        if result_file.is_file() and (result := read_json(result_file)).get("key") == key:
            return result, psfs_file
    return None


def uncached(settings: BenchSettings, apertures: list[str], focuses: list[float], out_dir: str | Path) -> int:
    """How many of these configurations have no cached result in ``out_dir``: those a run
    computes, and trains networks for (the benchmark's limit counts these)."""
    from ..apertures import load_aperture

    configs = [(load_aperture(a), f) for a in apertures for f in focuses]
    return sum(cached_result(Path(out_dir) / "configs" / config_name(aperture, f), config_key(settings, aperture, f))
               is None for aperture, f in configs)


def run_config(settings: BenchSettings, aperture_source: str, focus: float, out_dir: str, executor=None,
               progress: bool = False) -> dict:
    """Compute (or read from the cache) one configuration's result; returns it.

    ``executor`` builds the configuration's datasets (this process when None);
    ``progress`` shows every stage's progress bar.
    """
    from ..apertures import load_aperture

    aperture = load_aperture(aperture_source)
    work = Path(out_dir) / "configs" / config_name(aperture, focus)
    key = config_key(settings, aperture, focus)
    cached = cached_result(work, key)
    if cached is None:
        # two runs into one --out (masks side by side) never compute one configuration at
        # once: the second waits, and takes up what the first wrote
        with held(work, waiting=lambda line: print(line, file=sys.stderr, flush=True)):
            cached = cached_result(work, key)
            if cached is None:
                return _computed_config(settings, aperture, aperture_source, focus, work, key, executor, progress)
    result, psfs_file = cached
    return {**with_sweeps(result, settings), "cached": True, "_dir": str(work), "_psfs": str(psfs_file)}


def _computed_config(settings: BenchSettings, aperture, aperture_source: str, focus: float, work: Path, key: str,
                     executor, progress: bool) -> dict:
    from ..apertures import check_printability
    from .symmetry import tells_front_from_back

    work.mkdir(parents=True, exist_ok=True)
    result_file, psfs_file = cache_files(work, key)
    t_start = t0 = time.perf_counter()
    psfs, crit = psfs_and_criteria(settings, aperture, focus)
    with atomic_path(psfs_file) as tmp, open(tmp, "wb") as fh:  # a file object: savez adds no suffix
        np.savez_compressed(fh, psfs=psfs, depths=np.asarray(settings.depths))
    t_criteria = time.perf_counter() - t0
    report = check_printability(aperture)
    result = {
        "key": key,
        "aperture": aperture.name,
        "aperture_source": aperture_source,
        "aperture_sha256": aperture.sha256,
        "focus_distance": focus,
        "criteria": crit,
        "printable": report.printable,
        "printability": report.summary(),
        "tells_front_from_back": tells_front_from_back(aperture.raster(256)),
        "open_area_mm2": aperture.open_area_mm2,
        "open_fraction": aperture.open_fraction,
        "f_number": aperture.f_number(16.0),
        "light_f_number": aperture.light_f_number(16.0),
        "learned": None,
        "seconds": {"criteria": round(t_criteria, 1)},
    }
    if settings.learned:
        if settings.seeds < 1:
            raise OptisimError(f"--seeds {settings.seeds}: at least one training seed is needed")
        t0 = time.perf_counter()
        result["learned"] = learned_error(settings, aperture_source, focus, work, executor, progress)
        result["seconds"]["learned"] = round(time.perf_counter() - t0, 1)
    result["seconds"]["total"] = round(time.perf_counter() - t_start, 1)
    write_json(result_file, result)
    return {**with_sweeps(result, settings), "cached": False, "_dir": str(work), "_psfs": str(psfs_file)}


def sweep_distances(recipe_name: str, sets: tuple[str, ...]) -> tuple[str, list[float] | None]:
    """A benchmark recipe's name, and each sample's distance where it sweeps a list of
    distances (sample i at ``distances[i % len]``: the box), else None (random scenes)."""
    from ..factory.recipe import load_recipe

    recipe = load_recipe(recipe_name, list(sets))
    distances = recipe.scenes.distances
    return recipe.name, ([float(distances[i % len(distances)]) for i in range(recipe.samples)] if distances else None)


def with_sweeps(result: dict, settings: BenchSettings) -> dict:
    """The result with each learned error table's sample distances (``sample_distances_m``,
    None for random scenes), for the systematic-sweep intervals of :mod:`.stats`. They follow
    from the settings alone, so results cached before they were recorded get them too."""
    learned = result.get("learned")
    if not learned:
        return result
    sweeps = dict(sweep_distances(s.recipe, s.sets) for s in settings.scenes)
    learned = {**learned, "sample_distances_m": sweep_distances(settings.eval_recipe, settings.eval_sets)[1],
               "scenes": {name: {**there, "sample_distances_m": sweeps.get(name)}
                          for name, there in (learned.get("scenes") or {}).items()}}
    return {**result, "learned": learned}


def run_benchmark(settings: BenchSettings, apertures: list[str], focuses: list[float], out_dir: str | Path,
                  executor, progress: bool = True) -> list[dict]:
    """Every configuration, through ``executor`` (cached ones are not recomputed)."""
    from ..apertures import load_aperture
    from ..progress import progress as bar

    if not apertures or not focuses:
        raise OptisimError("the benchmark needs at least one aperture and one focus distance")
    labels = aperture_labels([load_aperture(a) for a in apertures])
    tasks = [(settings, a, f, str(out_dir)) for a in apertures for f in focuses]
    start = time.perf_counter()
    with bar(total=len(tasks), desc="configurations", unit="config", enabled=progress) as b:
        def done(i: int, result: dict) -> None:
            b.update()
            b.write(progress_line(result, time.perf_counter() - start))

        results = executor.run(run_config, tasks, done)
    return [{**r, "aperture": labels[i // len(focuses)]} for i, r in enumerate(results)]


def aperture_labels(apertures: list) -> list[str]:
    """Each aperture's name in the report: its name, or, where masks of other content share
    it (every design writes ``mask.svg``), the name and the start of its sha256, as its
    configuration folder. The same mask twice is refused: it would be compared with itself."""
    by_sha: dict[str, str] = {}
    for a in apertures:
        if a.sha256 in by_sha:
            raise OptisimError(f"the same mask was given twice: {by_sha[a.sha256]} and {a.source}")
        by_sha[a.sha256] = a.source
    names = [a.name for a in apertures]
    return [a.name if names.count(a.name) == 1 else unique_name(a) for a in apertures]


def progress_line(result: dict, elapsed: float) -> str:
    """One line per finished configuration: its name, its own time, and its L1."""
    name = Path(result["_dir"]).name
    if result.get("cached"):
        took = "from the cache"
    else:
        took = f"{result['seconds'].get('total', 0):.0f} s" + "".join(
            f", {k} {v:.0f} s" for k, v in result["seconds"].items() if k != "total")
    learned = result.get("learned")
    l1 = (f"; L1 {100 * learned['l1_m']:.1f} cm (seeds "
          + ", ".join(f"{100 * v:.1f}" for v in np.nanmean(np.asarray(learned["errors_m"], dtype=float), axis=1))
          + ")" if learned else "")
    return f"{name}: {took}{l1} (elapsed {elapsed / 60:.1f} min)"
