"""``optisim bench apertures``: every aperture at every focus distance, one report."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from . import _checks as checks

ORDER = 70


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="benchmark aperture designs before printing them")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    a = verbs.add_parser("apertures", help="criteria, learned error and printability of every aperture and focus",
                         description="Compare apertures: PSFs across depth and the analytic criteria of the "
                                     "coded-aperture literature, a network trained per configuration on composed "
                                     "planar-wall data and evaluated on the rendered box benchmark, printability "
                                     "and throughput. Writes report.html, report.md, results.csv and the figures.")
    a.add_argument("--apertures", default="pinhole,open,zhou1,zhou2,levin,w",
                   help="comma list of built-in names and/or SVG (or STL) files of your own")
    a.add_argument("--focus", default="0.25,0.5,0.75", help="focus distances in metres, comma list")
    a.add_argument("--out", required=True, type=Path, help="output directory (also the cache of finished configs)")
    size = a.add_mutually_exclusive_group()
    size.add_argument("--quick", action="store_true", help="a CPU-sized run (small datasets, the quick network)")
    size.add_argument("--medium", action="store_true",
                      help="CPU settings that tell masks apart at one focus distance (12-33 min for the six masks "
                           "on 2 cores; README)")
    size.add_argument("--tiny", action="store_true", help="the smallest settings: every stage, no accuracy (tests)")
    a.add_argument("--no-learned", action="store_true", help="analytic criteria and printability only")
    a.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="configurations computed in parallel (default: every core, %(default)s here)")
    a.add_argument("--seeds", type=int, default=None,
                   help="training seeds per configuration, for the 95 %% intervals and paired tests "
                        "(default: 3; 2 with --quick, --medium and --tiny)")
    add_scene_samples(a)
    a.add_argument("--executor", choices=["local", "ray"], default="local")
    a.add_argument("--address", default=None, help="Ray cluster address")
    a.add_argument("--camera", type=Path, default=None,
                   help="camera TOML (e.g. from optisim calibrate psf); --focus still sets the focus distances")
    a.add_argument("--learned-sensor", choices=["small", "crop"], default="small",
                   help="the learned part's 320 x 180 pixels: small (the camera's field of view at 4x its pitch, the "
                        "default) or crop (its centre at its own pitch, the PSF as the real sensor samples it; a "
                        "configuration takes 5-9x as long; masks rank differently, README)")
    a.add_argument("--export-winner", type=Path, default=None, metavar="FILE.stl",
                   help="export the best-ranked aperture as an STL for printing")
    checks.add_allow_large(a)
    a.set_defaults(func=run_apertures)


def add_scene_samples(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene-samples", type=checks.integer(1), default=None, metavar="N",
                   help="scenes in each further set of the benchmark (clutter, edges; default: their recipes' 32 "
                        "and 24): a larger set holds the smaller one and narrows the intervals the scenes' spread "
                        "makes; the networks trained are taken up")


def with_scene_samples(settings, args: argparse.Namespace):
    """``settings`` with --scene-samples scenes in each further set (as they are without it)."""
    from ..errors import OptisimError

    if args.scene_samples is None:
        return settings
    if not settings.scenes:
        raise OptisimError("--scene-samples: these settings evaluate no further scene (use the medium or the "
                           "full settings)")
    checks.check_limit("samples", args.scene_samples, args.allow_large, f"--scene-samples {args.scene_samples}")
    return settings.with_scene_samples(args.scene_samples)


def bench_settings(args: argparse.Namespace):
    """The settings its size flag names (the full ones without one)."""
    from ..design.run import BenchSettings

    for size in ("tiny", "quick", "medium"):
        if getattr(args, size, False):
            return getattr(BenchSettings, size)()
    return BenchSettings()


def check_cost(settings, configurations: int, allow_large: bool) -> None:
    """Refuse a benchmark whose networks would train beyond the limit: ``configurations``
    are those without a cached result, which a rerun does not train again."""
    checks.check_limit("bench_training", configurations * settings.training_passes(), allow_large,
                       f"{configurations} configuration(s) x {settings.seeds} seed(s)")


def run_apertures(args: argparse.Namespace) -> int:
    import dataclasses

    from ..apertures import export_stl, load_aperture
    from ..design.report import best_sentence, best_rows, summary_rows, write_report
    from ..design.run import LEARNED_SENSORS, run_benchmark, uncached
    from ..design.stats import OWN_SEEDS
    from ..errors import OptisimError
    from ..factory.executors import make_executor
    from ..io import check_resumable_folder, mark_output_folder

    check_resumable_folder(args.out)  # it resumes from its own cache, and never writes into a user's folder
    apertures = [a.strip() for a in args.apertures.split(",") if a.strip()]
    for name in apertures:
        load_aperture(name)  # an unknown name or a bad file fails here, before any work
    try:
        focuses = [float(f) for f in args.focus.split(",") if f.strip()]
    except ValueError:
        raise OptisimError(f"--focus {args.focus!r}: expected metres, e.g. 0.25,0.5,0.75") from None
    if any(f <= 0.016 for f in focuses):
        raise OptisimError("--focus: every focus distance must exceed the 16 mm focal length")
    settings = bench_settings(args)
    if args.no_learned:
        settings = dataclasses.replace(settings, learned=False)
    if args.seeds is not None:
        if args.seeds < 1:
            raise OptisimError(f"--seeds {args.seeds}: at least one training seed is needed")
        settings = dataclasses.replace(settings, seeds=args.seeds)
    settings = with_scene_samples(settings, args)
    if args.camera is not None:
        from ..config import CameraConfig, from_dict, load_toml

        settings = dataclasses.replace(settings, camera=from_dict(CameraConfig, load_toml(args.camera),
                                                                  f"{args.camera}: "))
    settings = dataclasses.replace(settings, learned_sensor=args.learned_sensor)
    check_cost(settings, uncached(settings, apertures, focuses, args.out), args.allow_large)
    mark_output_folder(args.out)
    with make_executor(args.executor, args.workers, args.address) as executor:
        results = run_benchmark(settings, apertures, focuses, args.out, executor)
    computed = sum(not r["cached"] for r in results)
    mode = next((m for m in ("tiny", "quick", "medium") if getattr(args, m)), "full")
    notes = [f"{len(apertures)} apertures x {len(focuses)} focus distances, {mode} settings, "
             f"{settings.seeds} training seed(s) per configuration; {computed} configuration(s) computed, "
             f"{len(results) - computed} from the cache. Criteria from analytic PSFs at the camera's "
             f"{settings.camera.sensor.pixel_pitch * 1e6:.3g} um pitch; learned error on "
             f"{LEARNED_SENSORS[settings.learned_sensor]}: the mean over seeds and benchmark samples of each "
             "sample's L1, with a 95 % interval over both (the seeds' shared effect pooled over the "
             f"configurations; from {OWN_SEEDS} seeds on, each one's own from its own seeds). "
             "The ranking is the box benchmark's; each further scene has its own L1, interval and rank."]
    paths = write_report(results, args.out, notes=notes)
    rows = summary_rows(results)
    best = best_rows(rows)[0]
    print(f"computed {computed} of {len(results)} configurations; {best_sentence(rows)}")
    print(f"report: {paths['html']}")
    if args.export_winner is not None:
        source = next(r["aperture_source"] for r in results if r["aperture"] == best["aperture"])
        export_stl(load_aperture(source), args.export_winner)
        print(f"wrote {args.export_winner}")
    return 0
