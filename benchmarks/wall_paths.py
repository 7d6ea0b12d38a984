"""One wall through both image formations: the bank's convolution renderer and the
rendered path (the layered renderer, and with ``--traced`` also the reference that
light-traces every path through the coded sensor), on the small camera's centre.

The wall (albedo 0.5 or ``--albedo``, at 1.0 m or ``--depth``) drifts sideways at 0.1 m/s; prints events
per lit pixel, the share of lit pixels and the events per dot of each, with the sensor
warmed up (``warmup``, both paths) and started fresh at the window (``warmup = 0``).

With ``--servo N`` the wall is seen as the recipes see it instead, under the servo rig's
rocking, over N windows in each path (the bank's N phases of planar_wall; N rendered
box-benchmark samples of the wall, whose window starts are drawn at random): the mean
and its standard error of the lit share, the events per frame and per lit pixel.

With ``--matched`` each rendered sample takes the window of the bank phase of its index,
so the two paths are compared window by window: the ratios of events and of lit pixels,
the frames' lag-1 autocorrelation (wider footprints, or less grain, raise it), the
sub-pixel shift between them (a parallax difference), and with ``--run DIR`` the depth a
trained network reads from each (the median over the view; both paths' frames whole, the
bank's also thinned binomially to the rendered events).

    .venv/bin/python benchmarks/wall_paths.py [--size 96x64] [--depth 1.0] [--traced] [--spp 256]
    .venv/bin/python benchmarks/wall_paths.py --servo 32 [--size 160x96] [--depth 2.5] [--albedo 0.45]
    .venv/bin/python benchmarks/wall_paths.py --servo 16 --matched --size 320x180 --depth 2.5 --albedo 0.4 --run RUN
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from optisim.factory import bank, rendered
from optisim.factory.compare import dots
from optisim.factory.recipe import load_recipe


def stats(frame) -> str:
    counts, _ = dots(frame)
    lit = frame > 0
    return (f"{frame[lit].mean():6.3f} events per lit pixel, {lit.mean():6.3f} lit, "
            f"{counts.mean():6.2f} events per dot ({counts.size} dots)")


def mean_and_error(values) -> str:
    values = np.asarray(values, dtype=np.float64)
    return f"{values.mean():.4g} +- {values.std(ddof=1) / np.sqrt(values.size):.2g}"


def servo_stats(frames) -> str:
    lit = [(f.sum(0) > 0).mean() for f in frames]
    events = [f.sum() for f in frames]
    per_lit = [f.sum(0)[f.sum(0) > 0].mean() for f in frames]
    return (f"lit {mean_and_error(lit)}, events per frame {mean_and_error(events)}, "
            f"events per lit pixel {mean_and_error(per_lit)}")


def lag1(frame: np.ndarray) -> float:
    """Lag-1 autocorrelation of an event frame, mean of the horizontal and vertical."""
    g = frame - frame.mean()
    return float(((g[:, 1:] * g[:, :-1]).mean() + (g[1:] * g[:-1]).mean()) / 2 / (g * g).mean())


def matched_report(by_bank: list, by_render: list, run: str | None) -> None:
    """Window by window: the two paths' events, lit pixels, correlation, shift and reading."""
    from skimage.registration import phase_cross_correlation

    a = [f.sum(0).astype(np.float64) for f in by_bank]
    b = [f.sum(0).astype(np.float64) for f in by_render]
    shifts = np.array([phase_cross_correlation(x[8:-8, 8:-8], y[8:-8, 8:-8], upsample_factor=20,
                                               normalization=None)[0] for x, y in zip(a, b)])
    events = [y.sum() / x.sum() for x, y in zip(a, b)]
    lit = [(y > 0).mean() / (x > 0).mean() for x, y in zip(a, b)]
    print(f"  matched: events rendered / bank {mean_and_error(events)}, lit {mean_and_error(lit)}")
    print(f"  lag-1 autocorrelation bank {np.mean([lag1(x) for x in a]):.4f}, rendered - bank "
          f"{mean_and_error([lag1(y) - lag1(x) for x, y in zip(a, b)])}; shift (y, x) {mean_and_error(shifts[:, 0])}, "
          f"{mean_and_error(shifts[:, 1])} px")
    if run is None:
        return
    import torch

    from optisim.train.checkpoint import load_trained_model

    model, _, _ = load_trained_model(run, "cpu")

    def reading(frames) -> np.ndarray:
        with torch.no_grad():
            pred = model(torch.from_numpy(np.stack(frames)[:, None].astype(np.float32))).numpy()[:, 0]
        return np.median(pred[:, 20:-20, 20:-20].reshape(len(frames), -1), axis=1)

    rng = np.random.default_rng(0)
    thinned = [rng.binomial(x.astype(np.int64), float(np.mean(events))).astype(np.float64) for x in a]
    ra, rb, rt = reading(a), reading(b), reading(thinned)
    print(f"  {run} reads (median over the view, m): bank {mean_and_error(ra)}, rendered {mean_and_error(rb)}, "
          f"rendered - bank {mean_and_error(rb - ra)}; the bank thinned to the rendered events {mean_and_error(rt)}")


def servo_windows(width: int, height: int, depth: float, albedo: float, windows: int, matched: bool = False,
                  run: str | None = None) -> None:
    """The wall under the recipes' servo motion, over many windows in both paths."""
    common = [f"camera.sensor.width={width}", f"camera.sensor.height={height}"]
    composed = load_recipe("planar_wall", common + [
        f"bank.albedo=[{albedo},{albedo}]", f"bank.depth_min={depth}", f"bank.depth_max={1.5 * depth}",
        "bank.depth_count=2", f"bank.phases={windows}", f"layout.depth_min={depth}",
        f"layout.depth_max={1.5 * depth}"])
    m = bank.margin(composed)
    t0 = time.perf_counter()
    by_bank = [bank.render_entry(composed, bank.BankEntry(0, 0, p))[:, m:-m, m:-m] for p in range(windows)]
    print(f"servo, wall at {depth:.2f} m, albedo {albedo}, {windows} windows, bank:     {servo_stats(by_bank)} "
          f"({time.perf_counter() - t0:.0f} s)")
    end_to_end = load_recipe("box_obstacle_eval", common + [
        "scenes.scene=wall", f"scenes.distances=[{depth}]", f"samples={windows}",
        "scenes.distance_key=objects.wall.distance", f"scenes.overrides=[\"objects.wall.albedo={albedo}\"]"])
    t0 = time.perf_counter()
    starts = [bank.phase_start(composed, 0, p) if matched else None for p in range(windows)]
    by_render = [rendered.render_sample(end_to_end, i, start=starts[i])[0] for i in range(windows)]
    print(f"servo, wall at {depth:.2f} m, albedo {albedo}, {windows} windows, rendered: {servo_stats(by_render)} "
          f"({time.perf_counter() - t0:.0f} s)")
    if matched:
        matched_report(by_bank, by_render, run)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="96x64", help="sensor WIDTHxHEIGHT, pixels")
    parser.add_argument("--depth", type=float, default=1.0, help="the wall's distance, metres")
    parser.add_argument("--traced", action="store_true", help="also the traced renderer (the reference)")
    parser.add_argument("--spp", type=int, default=256, help="light paths per pixel of the traced renderer")
    parser.add_argument("--servo", type=int, default=0, metavar="N",
                        help="the recipes' servo motion over N windows in each path instead of a drift")
    parser.add_argument("--albedo", type=float, default=0.5, help="the wall's albedo")
    parser.add_argument("--matched", action="store_true", help="with --servo: the same windows in both paths")
    parser.add_argument("--run", help="with --matched: a training run whose network reads both paths' frames")
    args = parser.parse_args()
    width, height = (int(v) for v in args.size.split("x"))
    if args.servo:
        servo_windows(width, height, args.depth, args.albedo, args.servo, args.matched, args.run)
        return
    common = [f"camera.sensor.width={width}", f"camera.sensor.height={height}", "motion.kind=linear",
              "motion.velocity=[0.1,0.0,0.0]"]
    for warmup in (None, 0.0):
        extra = [] if warmup is None else [f"warmup={warmup}"]
        # a two-depth bank whose first depth is the wall's
        near, far = args.depth, 1.5 * args.depth
        composed = load_recipe("quick", common + extra + [
            f"bank.albedo=[{args.albedo},{args.albedo}]", f"bank.depth_min={near}", f"bank.depth_max={far}",
            "bank.depth_count=2", f"layout.depth_min={near}", f"layout.depth_max={far}"])
        depth = float(composed.bank.depths[0])
        m = bank.margin(composed)
        label = f"warm-up {composed.warmup * 1e3:.0f} ms, wall at {depth:.2f} m"
        t0 = time.perf_counter()
        by_bank = bank.render_entry(composed, bank.BankEntry(0, 0, 0))[0, m:-m, m:-m]
        print(f"{label}, bank:     {stats(by_bank)} ({time.perf_counter() - t0:.0f} s)")
        for renderer in ("layered", "traced") if args.traced else ("layered",):
            end_to_end = load_recipe("quick", common + extra + [
                "kind=rendered", "scenes.scene=wall", f"scenes.distances=[{depth}]",
                "scenes.distance_key=objects.wall.distance",
                f"scenes.overrides=[\"objects.wall.albedo={args.albedo}\"]",
                f"render.renderer=\"{renderer}\"", f"render.spp={args.spp}"])
            t0 = time.perf_counter()
            by_render = rendered.render_sample(end_to_end, 0)[0][0]
            print(f"{label}, {renderer + ':':9} {stats(by_render)} ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
