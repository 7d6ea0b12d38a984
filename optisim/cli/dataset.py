"""``optisim dataset build|verify|show|compare``."""

from __future__ import annotations

import argparse
from pathlib import Path

from . import _checks as checks

ORDER = 40


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("dataset", help="build, verify and look at datasets of event frames with depth")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)

    b = verbs.add_parser("build", help="build a dataset from a recipe (dataset/*.toml)",
                         description="Build the shards of a recipe; --resume continues a killed build.")
    b.add_argument("recipe", help="recipe file or built-in name (quick, planar_wall, clutter_eval, box_obstacle_eval)")
    b.add_argument("--out", required=True, type=Path, help="dataset directory")
    b.add_argument("--workers", type=checks.integer(1, 1025), default=1, help="parallel workers (default 1)")
    b.add_argument("--executor", choices=["local", "ray"], default="local", help="local process pool or Ray")
    b.add_argument("--address", default=None, help="Ray cluster address (default: start a local Ray)")
    b.add_argument("--resume", action="store_true", help="skip shards already complete and verified")
    b.add_argument("--no-progress", action="store_true", help="no progress bar")
    b.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="override a recipe field (dotted TOML key), repeatable")
    b.add_argument("--camera", type=Path, default=None,
                   help="camera TOML (e.g. from optisim calibrate psf) replacing the recipe's camera values")
    checks.add_allow_large(b)
    b.set_defaults(func=run_build)

    v = verbs.add_parser("verify", help="recheck every shard's checksum against the manifest")
    v.add_argument("path", type=Path)
    v.set_defaults(func=run_verify)

    s = verbs.add_parser("show", help="draw a grid of samples (event frame beside depth)")
    s.add_argument("path", type=Path)
    s.add_argument("--out", required=True, type=Path, help="PNG file")
    s.add_argument("--count", type=checks.integer(1, 101), default=6, help="samples to draw, 1 to 100 (default 6)")
    checks.add_overwrite(s, "an existing PNG file")
    s.set_defaults(func=run_show)

    c = verbs.add_parser("compare", help="compare the event statistics of two datasets of one scene family",
                         description="Events per lit pixel, per-dot counts, valid pixels without events, power "
                                     "spectra and the PSF each dataset implies; writes compare.json and compare.png.")
    c.add_argument("a", type=Path, help="dataset directory (e.g. a composed set)")
    c.add_argument("b", type=Path, help="dataset directory (e.g. a rendered set of the same scenes)")
    c.add_argument("--out", required=True, type=Path, help="output directory")
    c.add_argument("--samples", type=checks.integer(1, 10001), default=64,
                   help="samples read from each, 1 to 10000 (default 64)")
    checks.add_overwrite(c, "an output folder compare wrote")
    c.set_defaults(func=run_compare)


def run_build(args: argparse.Namespace) -> int:
    from ..factory.build import build_dataset
    from ..factory.executors import make_executor
    from ..factory.recipe import load_recipe

    from ..config import blame_overrides

    from ..events.frames import channels

    camera = camera_overrides(args.camera) if args.camera is not None else []
    recipe = blame_overrides(lambda sets: load_recipe(args.recipe, camera + sets), args.sets)
    what = f"{recipe.name}: {recipe.samples} samples"
    checks.check_limit("samples", recipe.samples, args.allow_large, what)
    sensor = recipe.camera.sensor  # each sample: its event frame (float32 channels) and depth map (float32)
    per_sample = 4 * sensor.width * sensor.height * (channels(recipe.representation, recipe.bins) + 1)
    checks.check_limit("dataset_bytes", recipe.samples * per_sample, args.allow_large,
                       f"{what} of {sensor.width} x {sensor.height}")
    gpus = 1.0 if args.executor == "ray" and recipe.render.variant in ("cuda", "cuda_ad_mono") else 0.0
    with make_executor(args.executor, args.workers, args.address, gpus) as executor:
        meta = build_dataset(recipe, args.out, executor, resume=args.resume, progress=not args.no_progress)
    print(f"wrote {meta['samples']} samples in {len(meta['shards'])} shards to {args.out}")
    return 0


def camera_overrides(path: Path) -> list[str]:
    """A camera TOML as ``camera.<key>=<value>`` recipe overrides, one per value in the file."""
    import json

    from ..config import CameraConfig, from_dict, load_toml

    table = load_toml(path)
    from_dict(CameraConfig, table, f"{path}: ")  # a bad file is named in the error

    def leaves(node: dict, prefix: str) -> list[str]:
        out = []
        for key, value in node.items():
            if isinstance(value, dict):
                out += leaves(value, f"{prefix}{key}.")
            else:
                out.append(f"{prefix}{key}={json.dumps(value)}")  # JSON numbers and strings are TOML values
        return out

    return leaves(table, "camera.")


def run_verify(args: argparse.Namespace) -> int:
    from ..factory.build import verify_dataset

    problems = verify_dataset(args.path)
    for problem in problems:
        print(problem)
    print(f"{args.path}: {'OK' if not problems else f'{len(problems)} problem(s)'}")
    return 0 if not problems else 1


def run_show(args: argparse.Namespace) -> int:
    from ..factory.build import show_dataset
    from ..io import check_output_file

    check_output_file(args.out, overwrite=args.overwrite, suffix=".png")
    print(f"wrote {show_dataset(args.path, args.out, args.count)}")
    return 0


def run_compare(args: argparse.Namespace) -> int:
    from ..factory.compare import compare_datasets

    result = compare_datasets(args.a, args.b, args.out, args.samples, overwrite=args.overwrite)
    r = result["ratios_a_over_b"]
    for key in ("events_per_lit_pixel", "events_per_dot", "valid_without_events", "nyquist_power_x"):
        print(f"{key}: a {result['a'][key] if key != 'events_per_dot' else result['a'][key]['mean']:.3f}, "
              f"b {result['b'][key] if key != 'events_per_dot' else result['b'][key]['mean']:.3f}, "
              f"a/b {r[key]:.3f}" if r[key] is not None else f"{key}: not defined")
    tv = [f"{row['depth_lo_m']:g}-{row['depth_hi_m']:g} m {row['total_variation']:.2f}"
          for row in result["by_depth"] if row["total_variation"] is not None]
    print(f"implied PSF total variation: {', '.join(tv) or 'no depth bin with dots in both'}")
    per_dot = [f"{ra['depth_lo_m']:g}-{ra['depth_hi_m']:g} m "
               f"{ra['events_per_dot_median']:g} / {rb['events_per_dot_median']:g}"
               for ra, rb in zip(result["a"]["by_depth"], result["b"]["by_depth"])
               if ra["events_per_dot_median"] is not None and rb["events_per_dot_median"] is not None]
    print(f"events per dot by the dot's depth (median, a / b): "
          f"{', '.join(per_dot) or 'no depth bin with dots in both'}")
    print(f"wrote {args.out / 'compare.json'} and {args.out / 'compare.png'}")
    return 0
