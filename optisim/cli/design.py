"""``optisim design aperture``: optimise a printable mask with the depth network, then benchmark it."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

from . import _checks as checks
from .bench import add_scene_samples, with_scene_samples

ORDER = 75

#: Most optimisation steps, over all starts (about 3 hours on 2 CPU cores).
MAX_STEPS = 20000
#: Most random starts of one design.
MAX_STARTS = 16
#: Largest learning rate of the mask's logits: a step as large as the starting logits.
MAX_MASK_LR = 1.0
#: Largest weight of the depth bound: at 100 a centimetre of bound outweighs a metre of L1.
MAX_BOUND_WEIGHT = 100.0
#: Most wall depths: a step costs about their number times one's (6: 0.5 s on 2 cores).
MAX_WALL_DEPTHS = 32


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("design", help="design a printable aperture for a focus distance and depth range")
    verbs = p.add_subparsers(dest="verb", metavar="VERB", required=True)
    a = verbs.add_parser(
        "aperture", help="optimise a mask jointly with the depth network, under printability",
        description="Optimise the mask (a grid of cells) and a depth network together, through a differentiable "
                    "model of the PSF and of the event frame, under the printing constraints of 'aperture "
                    "check'. Writes mask.svg, mask.stl, loss_curve.png, evolution.png and design.json, then "
                    "benchmarks the mask beside the six of the paper (bench apertures --quick, or --bench medium) unless "
                    "--no-bench.")
    a.add_argument("--focus", type=float, default=0.5, help="focus distance Z_f in metres (default 0.5)")
    a.add_argument("--depths", default="0.5:2.5", help="design depth range MIN:MAX in metres (default 0.5:2.5)")
    a.add_argument("--out", required=True, type=Path, help="output directory")
    a.add_argument("--camera", type=Path, default=None,
                   help="camera TOML designed for (e.g. from optisim calibrate psf: its focal length, mask scale and, "
                        "with --sensor crop, pixel pitch; the benchmark beside the six takes it too); --focus still "
                        "sets the focus distance")
    a.add_argument("--init", default="random", metavar="MASK",
                   help="starting mask: random (default), a built-in (w, levin, zhou1, ...) or a mask file, such as "
                        "an earlier design's mask.svg to refine it; rastered on the grid")
    shape = a.add_mutually_exclusive_group()
    shape.add_argument("--grid", type=int, default=13, help="cells per side of the mask grid (default 13)")
    shape.add_argument("--free", action="store_true", help="free-form: cells one nozzle wide (21 x 21 at 0.4 mm)")
    a.add_argument("--seed", type=int, default=0, help="seeds the start, the layouts and the network")
    a.add_argument("--starts", type=int, default=1,
                   help="random starts, seeds SEED, SEED+1, ..., one after another; the mask whose network reads "
                        "held-out layouts best is kept, every start's mask written to OUT/starts/ (default 1)")
    a.add_argument("--steps", type=int, default=None,
                   help="optimisation steps (default 800; 6000 with --gpu); 0 writes the printable start itself, the "
                        "control a design is measured against")
    a.add_argument("--mask-lr", type=float, default=None,
                   help="Adam learning rate of the mask's logits (default 0.15: 7 steps flip a cell)")
    a.add_argument("--wall-depths", type=int, default=None,
                   help="wall depths the layouts are composed from, even in 1/Z (default 6; 16 with --gpu); a "
                        "step costs about their number times as much as one's")
    a.add_argument("--bound-weight", type=float, default=None,
                   help="weight of the depth bound in the loss: the Cramer-Rao bound of Levin et al.'s "
                        "discriminability between neighbouring wall depths, metres like the L1 (default 0: the L1 "
                        "alone)")
    a.add_argument("--min-open", type=float, default=None,
                   help="least open share of the 9 mm disc, the light throughput the mask keeps (default 0.15)")
    a.add_argument("--sensor", choices=["small", "crop"], default="small",
                   help="pixels the design and its benchmark image on: small (the field of view at 4x the full "
                        "pitch, the default) or crop (320 x 180 at the full sensor's own pitch; bench apertures "
                        "--learned-sensor; at the CPU defaults its design reads behind the W, and takes about "
                        "50 min on 2 cores: meant with --gpu, README)")
    size = a.add_mutually_exclusive_group()
    size.add_argument("--gpu", action="store_true", help="the full settings for a GPU (README)")
    size.add_argument("--tiny", action="store_true", help="the smallest settings: every stage, no accuracy (tests)")
    a.add_argument("--no-bench", action="store_true", help="skip the benchmark beside the six masks")
    a.add_argument("--bench", choices=["quick", "medium"], default="quick",
                   help="settings of the benchmark beside the six masks: quick (the default, within the 30-minute "
                        "CPU budget, tells no mask apart) or medium (tells masks apart: about 46 min on 2 cores, "
                        "11 with the --bench-out of an earlier --medium run)")
    a.add_argument("--seeds", type=int, default=None, help="training seeds of the benchmark (its settings' default)")
    add_scene_samples(a)
    a.add_argument("--bench-out", type=Path, default=None,
                   help="benchmark directory (default OUT/benchmark); an earlier 'bench apertures --quick' (or --medium) "
                        "directory with the same settings reuses its six masks' results")
    a.add_argument("--threads", type=checks.threads, default=checks.usable_cores(),
                   help="CPU threads of the optimisation, 1 to this machine's cores (default: every core, "
                        "%(default)s here); two designs side by side want 1 each: more threads than cores ran 20x "
                        "slower")
    a.add_argument("--device", choices=["cpu", "cuda"], default=None,
                   help="where the optimisation runs (default: CUDA if torch sees it, else the CPU)")
    a.add_argument("--workers", type=int, default=os.cpu_count() or 1,
                   help="benchmark configurations in parallel (default: every core, %(default)s here)")
    checks.add_allow_large(a)
    a.set_defaults(func=run_design)


def parse_range(text: str, focus: float, focal_length: float) -> tuple[float, float]:
    from ..errors import OptisimError

    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise OptisimError(f"--depths {text!r}: expected MIN:MAX in metres, e.g. 0.5:2.5") from None
    if not focal_length < lo < hi:
        raise OptisimError(f"--depths {text!r}: need {focal_length:g} < MIN < MAX (metres beyond the "
                           f"{1e3 * focal_length:g} mm focal length)")
    if lo <= focus / 2:
        raise OptisimError(f"--depths {text!r}: MIN must exceed half the focus distance ({focus / 2:g} m), "
                           "where the blur in front of focus exceeds that of infinity")
    return lo, hi


def settings_from(args: argparse.Namespace):
    import dataclasses

    from ..apertures import load_aperture
    from ..design.grid import allowed_cells, disc_cells, free_grid
    from ..design.optimise import DesignSettings
    from ..errors import OptisimError

    camera = design_camera(args)
    focal = camera.lens.focal_length
    if args.focus <= focal:
        raise OptisimError(f"--focus {args.focus}: must exceed the {1e3 * focal:g} mm focal length")
    lo, hi = parse_range(args.depths, args.focus, focal)
    common = {"focus": args.focus, "depth_min": lo, "depth_max": hi, "init": args.init, "seed": args.seed,
              "sensor": args.sensor, "camera": camera}
    if args.tiny:
        settings = DesignSettings(**common, depth_count=2, phases=1, sharp_spp=2, steps=6, warmup_steps=2, batch=2,
                                  crop=(48, 80), network=(4, 8), snapshots=3, polish_steps=2,
                                  held_out_windows=2)
    elif args.gpu:
        settings = DesignSettings.gpu(**common)
    else:
        settings = DesignSettings(**common)
    grid = free_grid(settings.nozzle_mm) if args.free else args.grid
    cell = 9.0 / grid
    if not args.free and (grid < 3 or cell < settings.nozzle_mm):
        raise OptisimError(f"--grid {grid}: cells of {cell:.2f} mm; need 3 to {free_grid(settings.nozzle_mm)} cells "
                           f"per side so a cell is at least the {settings.nozzle_mm:g} mm nozzle (or use --free)")
    settings = dataclasses.replace(settings, grid=grid)
    if args.steps is not None:
        if not 0 <= args.steps <= MAX_STEPS:
            raise OptisimError(f"--steps {args.steps}: between 0 and {MAX_STEPS}")
        settings = dataclasses.replace(settings, steps=args.steps)
    if args.mask_lr is not None:
        if not 0 < args.mask_lr <= MAX_MASK_LR:
            raise OptisimError(f"--mask-lr {args.mask_lr}: between 0 and {MAX_MASK_LR:g} (the cells start at "
                               f"logits of +-{settings.start_logit:g})")
        settings = dataclasses.replace(settings, lr_mask=args.mask_lr)
    if args.wall_depths is not None:
        if not 2 <= args.wall_depths <= MAX_WALL_DEPTHS:
            raise OptisimError(f"--wall-depths {args.wall_depths}: between 2 and {MAX_WALL_DEPTHS}")
        settings = dataclasses.replace(settings, depth_count=args.wall_depths)
    if args.bound_weight is not None:
        if not 0 <= args.bound_weight <= MAX_BOUND_WEIGHT:
            raise OptisimError(f"--bound-weight {args.bound_weight}: between 0 and {MAX_BOUND_WEIGHT:g}")
        settings = dataclasses.replace(settings, bound_weight=args.bound_weight)
    if args.min_open is not None:
        most = float(allowed_cells(grid, settings.nozzle_mm).sum() / disc_cells(grid))
        if not 0 < args.min_open <= most:
            raise OptisimError(f"--min-open {args.min_open}: between 0 and {most:.2f} (the share of the disc whose "
                               f"{grid} x {grid} cells lie inside the rim)")
        settings = dataclasses.replace(settings, min_open_fraction=args.min_open)
    if not 1 <= args.starts <= MAX_STARTS:
        raise OptisimError(f"--starts {args.starts}: between 1 and {MAX_STARTS}")
    if args.init != "random":
        load_aperture(args.init)  # one line for an unknown name or an unreadable file, before any work
    if args.starts > 1 and args.init != "random":
        raise OptisimError(f"--starts {args.starts}: several starts need --init random (--init {args.init} is one mask)")
    if args.starts * settings.steps > MAX_STEPS:
        raise OptisimError(f"--starts {args.starts} x {settings.steps} steps = {args.starts * settings.steps}: "
                           f"at most {MAX_STEPS} steps in all")
    return dataclasses.replace(settings, starts=args.starts)


def design_camera(args: argparse.Namespace):
    """The camera of ``--camera``, or the full sensor's preset."""
    from ..config import CameraConfig, from_dict, load_toml

    if args.camera is None:
        return CameraConfig.preset("full")
    return from_dict(CameraConfig, load_toml(args.camera), f"{args.camera}: ")


def benchmark_settings(args: argparse.Namespace):
    """Settings of the benchmark beside the six masks: --bench's (--tiny's), with --seeds, on
    the design's --sensor and camera."""
    import dataclasses

    from ..design.run import BenchSettings

    bench = BenchSettings.tiny() if args.tiny else getattr(BenchSettings, args.bench)()
    bench = dataclasses.replace(bench, learned_sensor=args.sensor, camera=design_camera(args))
    bench = with_scene_samples(bench, args)
    return bench if args.seeds is None else dataclasses.replace(bench, seeds=args.seeds)


def run_design(args: argparse.Namespace) -> int:
    from ..apertures import BUILTIN_APERTURES
    from ..errors import OptisimError
    from ..io import check_resumable_folder, held
    from ..train.loop import resolve_device

    settings = settings_from(args)
    device = resolve_device(args.device)
    if args.seeds is not None and args.seeds < 1:
        raise OptisimError(f"--seeds {args.seeds}: at least one training seed is needed")
    bench = benchmark_settings(args)
    out = check_resumable_folder(args.out)
    check_resumable_folder(out / "starts")  # replaced by this run's starts, so it must be ours
    bench_out = check_resumable_folder(args.bench_out or out / "benchmark")
    if not args.no_bench:
        from ..design.run import uncached
        from .bench import check_cost

        # the six masks cached there are not trained again; the designed one always is
        check_cost(bench, uncached(bench, list(BUILTIN_APERTURES), [settings.focus], bench_out) + 1, args.allow_large)
    with held(out):  # a second design into the same --out while this one runs is refused
        return design_and_bench(args, settings, device, bench, out, bench_out)


def design_and_bench(args: argparse.Namespace, settings, device, bench, out: Path, bench_out: Path) -> int:
    """The design (and its benchmark beside the six, unless --no-bench) of checked options."""
    import torch

    from ..apertures import BUILTIN_APERTURES
    from ..design.optimise import (check_recipe_window, optimise_starts, sharp_walls, wall_recipe, work_units,
                                   write_design)
    from ..design.symmetry import crosses_focus
    from ..io import check_resumable_folder, mark_output_folder
    from ..progress import progress

    # every core by default: the walls' FFTs take 1.45x less on 2 than on 1; the thread
    # count fixes the order of the sums, so a design repeats on one machine at one count
    torch.set_num_threads(args.threads)
    recipe = wall_recipe(settings)
    check_recipe_window(settings, recipe)
    renders = settings.depth_count * settings.phases
    print(f"design: {settings.grid} x {settings.grid} grid from {settings.init}, Z_f = {settings.focus:g} m, "
          f"depths {settings.depth_min:g}-{settings.depth_max:g} m: {renders} sharp wall windows to render, "
          f"{settings.warmup_steps} + {settings.steps} steps on {device.type}"
          + (f" from each of {settings.starts} starts (seeds {settings.seed}-{settings.seed + settings.starts - 1})"
             if settings.starts > 1 else ""))
    if crosses_focus(settings.depth_min, settings.depth_max, settings.focus):
        print("the depth range crosses focus: the mask is kept from being centrosymmetric (front and back of focus "
              "would look alike)")
    with progress(total=renders, desc="sharp walls", unit="window") as bar:
        sharp, depths = sharp_walls(recipe, on_frame=bar.update)
    with progress(total=work_units(settings), desc="optimise", unit="step") as bar:
        def on_step(row: dict) -> None:
            bar.update()
            if row["step"] % 10 == 0:
                shown = {"stage": row["stage"], "l1_cm": f"{100 * row['l1_m']:.1f}"}
                if "open_fraction" in row:  # the polish and the score leave the mask as printed
                    shown["open"] = f"{row['open_fraction']:.2f}"
                bar.set_postfix(shown)

        result, starts = optimise_starts(settings, sharp, depths, recipe, on_step, device)
    # marked only now: a design stopped before its files leaves no folder behind, and one
    # the user filled meanwhile is refused rather than written into
    mark_output_folder(check_resumable_folder(out))
    if len(starts) > 1:
        print("held-out L1 of each start: " + ", ".join(f"seed {r.seed} {100 * r.held_out_l1_m:.1f} cm"
                                                        for r in starts) + f"; kept seed {result.seed}")
    paths = write_design(result, settings, out, starts)
    print(f"wrote {paths['svg']}, {paths['stl']} (printable), {paths['loss']}, {paths['evolution']} "
          f"in {sum(r.seconds for r in starts) / 60:.1f} min")
    if args.no_bench:
        return 0
    from ..design.report import scene_names, summary_rows, write_report
    from ..design.run import run_benchmark
    from ..factory.executors import make_executor

    apertures = [*BUILTIN_APERTURES, str(paths["svg"])]
    mark_output_folder(bench_out)
    with make_executor("local", args.workers, None) as executor:
        results = run_benchmark(bench, apertures, [settings.focus], bench_out, executor)
    write_report(results, bench_out, title="Designed mask beside the six",
                 notes=[f"The designed mask ({settings.grid} x {settings.grid} grid, from {settings.init}) and the "
                        f"six of the paper at Z_f = {settings.focus:g} m, {bench.seeds} training seeds each."])
    from ..design.report import paired_differences, separation

    scenes = scene_names(results)
    separations = {"box": separation(results), **{name: separation(results, name) for name in scenes}}
    rows = summary_rows(results, separations["box"], {name: separations[name] for name in scenes})
    print(verdict(rows, scenes, paired_differences(separations, "mask", settings.focus)))
    print(f"report: {bench_out / 'report.html'}")
    return 0


def verdict(rows: list[dict], scenes: list[str] = (), paired: dict[str, dict] | None = None) -> str:
    """The designed mask against the best of the six, in the target's terms: on the box and
    on every further scene of the benchmark (``scenes``, by name), one line each, with the
    paired difference where ``paired`` (``{"box" or scene: {aperture: Interval}}``) has it."""
    paired = paired or {}
    lines = [_verdict_on(rows, "", "box", paired.get("box", {})),
             *(_verdict_on(rows, f"{name}_", name, paired.get(name, {})) for name in scenes)]
    reached = all(line.endswith(": reached") for line in lines)
    return "\n".join([*lines, f"target on {1 + len(scenes)} benchmark(s): {'reached' if reached else 'not reached'}"])


def _verdict_on(rows: list[dict], prefix: str, where: str, paired: dict) -> str:
    l1, interval = f"{prefix}l1_cm", f"{prefix}l1_interval_cm"
    mine = next(r for r in rows if r["aperture"] == "mask")
    others = [r for r in rows if r["aperture"] != "mask" and r.get(l1, "") != ""]
    best = min(others, key=lambda r: r[l1])
    low, high = (float(v) for v in mine[interval].strip("[]").split(","))
    b_low, b_high = (float(v) for v in best[interval].strip("[]").split(","))
    gain = 100 * (1 - mine[l1] / best[l1])
    separated = high < b_low
    d = paired.get(best["aperture"])
    pair = "" if d is None else f", paired {100 * d.mean:+.1f} cm [{100 * d.low:+.1f}, {100 * d.high:+.1f}]"
    return (f"designed mask on {where}: L1 {mine[l1]:.1f} cm [{low:.1f}, {high:.1f}] against {best['aperture']}, "
            f"the best of the six, {best[l1]:.1f} cm [{b_low:.1f}, {b_high:.1f}]: {gain:+.0f} % "
            f"({'intervals do not overlap' if separated else 'intervals overlap'}{pair}); target (>= 10 % lower, "
            f"non-overlapping): {'reached' if gain >= 10 and separated else 'not reached'}")
