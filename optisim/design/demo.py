"""The end-to-end demo: every stage once, on small defaults, with a report."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..io import check_output_dir
from .run import SMALL_SET_LAYOUTS, BenchSettings, run_config

APERTURE, FOCUS = "w", 0.5


def demo_settings(tiny: bool) -> BenchSettings:
    if tiny:
        return BenchSettings.tiny()
    quick = BenchSettings.quick()
    return dataclasses.replace(
        quick,
        depths=tuple(np.round(np.arange(0.3, 2.51, 0.1), 3)),
        train_sets=("augment.flip_horizontal=0.0", "samples=128", "shard_size=16", "bank.depth_count=12",
                    "bank.phases=4", *SMALL_SET_LAYOUTS),
        train_config_sets=("epochs=15",),
        eval_sets=("samples=9", "shard_size=3", "scenes.distances=[0.5,0.75,1.0,1.25,1.5,1.75,2.0,2.25,2.5]"),
    )


def run_demo(out: str | Path, workers: int = 2, tiny: bool = False) -> tuple[Path, str]:
    """Run the demo into ``out``; returns the path of its HTML report and its headline
    (the learned L1 against the mean-depth baseline)."""
    import shutil

    from ..apertures import load_aperture
    from ..config import CameraConfig
    from ..factory.build import show_dataset
    from ..factory.executors import LocalExecutor
    from ..progress import progress
    from ..render.psf_bank import build_psf_bank
    from .report import write_report

    out = check_output_dir(out)
    settings = demo_settings(tiny)
    aperture = load_aperture(APERTURE)
    camera = CameraConfig.preset("full", focus_distance=FOCUS)
    depths = settings.depths
    print(f"1/3 PSF bank of {APERTURE} at Z_f = {FOCUS} m")
    with progress(total=len(depths), desc="PSF bank", unit="psf") as bar:
        build_psf_bank(aperture, camera, depths, out / "psf_bank", size=settings.psf_size, on_depth=bar.update)
    print("2/3 event-frame bank, composed training set, rendered box benchmark, training, evaluation")
    result = run_config(settings, APERTURE, FOCUS, str(out), executor=LocalExecutor(workers), progress=True)
    work = Path(result["_dir"])
    print("3/3 report")
    learned = result["learned"]
    datasets = learned["datasets"]
    show_dataset(work / datasets["train"], out / "training_samples.png", count=4)
    show_dataset(work / datasets["benchmark"], out / "benchmark_samples.png", count=3)
    # the report links figures by file name: those made in sub-folders are copied beside it
    nested = {out / "psf_bank" / "contact_sheet.png": "psf_contact_sheet.png",
              work / learned["runs"][0] / "loss_curve.png": "loss_curve.png",
              work / learned["box_evaluation"] / "samples.png": "eval_samples.png"}
    for source, name in nested.items():
        if source.is_file():
            shutil.copyfile(source, out / name)
    extra = [out / name for name in ("psf_contact_sheet.png", "training_samples.png", "benchmark_samples.png",
                                     "loss_curve.png", "eval_samples.png")]
    headline = (f"L1 {100 * learned['l1_m']:.1f} cm ({learned['l1_pct_of_range']:.1f} % of the range), against "
                f"{100 * learned['baseline_l1_m']:.1f} cm for predicting the mean training depth everywhere")
    notes = [f"W aperture at Z_f = {FOCUS} m: composed planar-wall training set of the factory, the quick network, "
             "evaluated on the box obstacle rendered end to end.", headline + "."]
    report = write_report([result], out, title="optisim demo", notes=notes,
                          extra_figures=[p for p in extra if p.is_file()])["html"]
    return report, headline
