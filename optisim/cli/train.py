"""``optisim train``, ``optisim eval``, ``optisim export``: the depth network's verbs."""

from __future__ import annotations

import argparse

ORDER = 60


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="train the depth network on a built dataset",
                       description="Train the depth network of a recipe (train/*.toml) on a dataset directory; "
                       "checkpoints every epoch into the run directory.")
    p.add_argument("recipe", help="training recipe TOML, e.g. train/quick.toml")
    p.add_argument("--data", required=True, metavar="DIR", help="dataset directory (manifest.json + shards)")
    p.add_argument("--out", required=True, metavar="RUN", help="run directory to create (or resume)")
    p.add_argument("--val", metavar="DIR", help="dataset for a validation loss after every epoch")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", dest="overrides",
                   help="override a recipe value, e.g. --set epochs=5 --set model.widths=[8,16,32]")
    p.add_argument("--resume", action="store_true", help="continue the run in --out from its last checkpoint")
    p.add_argument("--device", choices=["cpu", "cuda"], help="where to train (default: CUDA if available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_train)

    p = sub.add_parser("eval", help="evaluate a trained run: error against distance, plots",
                       description="Evaluate a run's network on a dataset: metrics.json (L1, % error, RMSE, "
                       "abs-rel, delta<1.25, per depth bin and object distance) and plots.")
    p.add_argument("run", help="run directory made by 'optisim train'")
    p.add_argument("--data", required=True, metavar="DIR", help="dataset directory to evaluate on")
    p.add_argument("--out", required=True, metavar="DIR", help="where metrics.json and the plots go")
    p.add_argument("--device", choices=["cpu", "cuda"], help="where to run (default: CUDA if available)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.add_argument("--overwrite", action="store_true", help="replace an output folder optisim wrote")
    p.set_defaults(func=run_eval)

    p = sub.add_parser("export", help="export a trained run's network to ONNX",
                       description="Export the network to ONNX with dynamic batch, height and width; "
                       "checked against torch with onnxruntime.")
    p.add_argument("run", help="run directory made by 'optisim train'")
    p.add_argument("--onnx", required=True, metavar="FILE.onnx", help="ONNX file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing ONNX file")
    p.set_defaults(func=run_export)


def run_train(args: argparse.Namespace) -> int:
    import csv
    from pathlib import Path

    from ..io import check_output_folder
    from ..train.checkpoint import CHECKPOINT, RUN
    from ..train.loop import LOG, train_model

    # a run folder (trained, or stopped before its first epoch) is train's own: it decides
    if not args.resume and not any((Path(args.out) / name).exists() for name in (CHECKPOINT, RUN)):
        check_output_folder(args.out)

    from ..config import blame_overrides

    config = blame_overrides(lambda sets: _load_config(args.recipe, sets), args.overrides)
    run = train_model(config, args.data, args.out, val_dir=args.val, resume=args.resume, device=args.device,
                      progress=not args.no_progress)
    with (run / LOG).open(newline="") as fh:
        last = list(csv.DictReader(fh))[-1]
    val = f", validation L1 {float(last['val_l1_m']):.4f} m" if last.get("val_l1_m") else ""
    print(f"trained {last['epoch']} epochs: train L1 {float(last['train_l1_m']):.4f} m{val}; run in {run}")
    return 0


def _load_config(recipe: str, sets: list[str]):
    """The training recipe with ``sets``; its errors name the recipe file."""
    from ..config import ConfigError, library_file
    from ..train.config import TRAIN_DIR, load_train_config

    try:
        return load_train_config(recipe, sets)
    except ConfigError as err:
        path = library_file(recipe, TRAIN_DIR, "training recipe")
        raise ConfigError(f"{path}: {err}") from None


def run_eval(args: argparse.Namespace) -> int:
    from ..io import atomic_dir, check_output_folder
    from ..train.evaluate import evaluate

    check_output_folder(args.out, overwrite=args.overwrite)
    with atomic_dir(args.out, overwrite=args.overwrite) as tmp:
        m = evaluate(args.run, args.data, tmp, device=args.device, progress=not args.no_progress)
    rows = m["by_object_distance"] or m["by_depth"]
    key = "object_distance_m" if m["by_object_distance"] else "depth_lo_m"
    print(f"{'object distance' if m['by_object_distance'] else 'depth bin from'} (m)   L1 (cm)   error (%)   "
          "baseline L1 (cm)")
    for r in rows:
        print(f"{r[key]:>20.2f}   {100 * r['l1_m']:7.2f}   {r['relative_error_pct']:9.2f}   "
              f"{100 * r['baseline_l1_m']:16.2f}")
    bands = [f"{r['edge_distance_lo_px']}{'-' + str(r['edge_distance_hi_px']) if r['edge_distance_hi_px'] else '+'} px "
             f"{100 * r['l1_m']:.1f} cm ({100 * r['share']:.0f} %)" for r in m["by_edge_distance"] if r["pixels"]]
    print("by distance to a depth edge: " + ", ".join(bands))
    print(f"overall: L1 {100 * m['l1_m']:.2f} cm ({m['l1_pct_of_range']:.2f} % of the {m['depth_range_m']:g} m range), "
          f"{m['relative_error_pct']:.2f} % of depth, RMSE {100 * m['rmse_m']:.2f} cm, "
          f"abs-rel {m['abs_rel']:.4f}, delta<1.25 {m['delta_1_25']:.3f}; "
          f"baseline L1 {100 * m['baseline_l1_m']:.2f} cm; written to {args.out}")
    return 0


def run_export(args: argparse.Namespace) -> int:
    from ..io import check_output_file
    from ..train.export import export_onnx

    check_output_file(args.onnx, overwrite=args.overwrite, option="--onnx")
    result = export_onnx(args.run, args.onnx)
    shapes = ", ".join("x".join(map(str, s)) for s in result.checked_shapes)
    print(f"wrote {result.path}: max |onnxruntime - torch| = {result.max_abs_diff:.2g} m at {shapes}")
    return 0
