"""Size, compute and CPU speed of the depth network at the three frame sizes.

    .venv/bin/python benchmarks/model.py [--recipe train/nightsight.toml] [--repeats 5] [--no-onnx]

Prints, per frame size (320x180, 640x360, 1280x720): GFLOPs per frame, milliseconds per
frame on this CPU (best of N) with torch (eager, float32, batch 1) and with onnxruntime (the
exported graph, as an embedded runtime runs it), and the achieved GFLOP/s as a share of
the CPU's dense-matmul throughput measured in the same run (the anchor). Then one training
step as `optisim train` takes it (the recipe's batch of crops: forward, L1, backward,
AdamW): GFLOPs, seconds (median of N), GFLOP/s, and what the recipe's epochs cost at
that rate for a training set of ``--samples``.

FLOPs are counted with ``torch.utils.flop_counter.FlopCounterMode``: convolutions and
matrix products, 2 FLOPs per multiply-add. Batch norm, ReLU, pooling, interpolation and
the log1p / sigmoid ends are not counted (a few per cent of the work at most).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from optisim.train.config import load_train_config
from optisim.train.export import export_model
from optisim.train.model import DepthNet, count_parameters
from timing import best_seconds

SIZES = [(180, 320), (360, 640), (720, 1280)]
REPO = Path(__file__).resolve().parents[1]


def matmul_gflops(repeats: int) -> float:
    """The anchor: float32 GFLOP/s of a 1024^3 matrix product on this CPU."""
    a, b = torch.rand(1024, 1024), torch.rand(1024, 1024)
    return 2 * 1024**3 / best_seconds(lambda: a @ b, repeats) / 1e9


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--recipe", type=Path, default=REPO / "train" / "nightsight.toml")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (default: torch's choice)")
    parser.add_argument("--no-onnx", action="store_true", help="skip the onnxruntime timings")
    parser.add_argument("--samples", type=int, default=2000, help="training-set size for the epoch estimate")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    recipe = load_train_config(args.recipe)
    config = recipe.model
    torch.manual_seed(0)
    model = DepthNet(config).eval()
    anchor = matmul_gflops(args.repeats)
    print(f"recipe {args.recipe.name}: widths {list(config.widths)}, stem stride {config.stem_stride}, "
          f"{count_parameters(model):,} parameters ({count_parameters(model) * 4 / 2**20:.1f} MiB float32)")
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads; anchor: 1024^3 matmul {anchor:.1f} GFLOP/s")

    session = None
    if not args.no_onnx:
        import onnxruntime

        with tempfile.TemporaryDirectory() as tmp:
            exported = export_model(model, Path(tmp) / "net.onnx")
            options = onnxruntime.SessionOptions()
            options.intra_op_num_threads = torch.get_num_threads()
            session = onnxruntime.InferenceSession(str(exported.path), options, providers=["CPUExecutionProvider"])
    print(f"{'frame':>10} {'GFLOPs':>8} {'torch ms':>9} {'GFLOP/s':>8} {'of anchor':>9} {'onnxrt ms':>10}")
    rng = np.random.default_rng(0)
    for h, w in SIZES:
        x = torch.from_numpy(rng.poisson(0.3, (1, config.in_channels, h, w)).astype(np.float32))
        with torch.inference_mode():
            with FlopCounterMode(display=False) as counter:
                model(x)
            flops = counter.get_total_flops()
            seconds = best_seconds(lambda: model(x), args.repeats)
        ort = ""
        if session is not None:
            feed = {"event_frame": x.numpy()}
            ort = f"{1e3 * best_seconds(lambda: session.run(None, feed), args.repeats):10.1f}"
        rate = flops / seconds / 1e9
        print(f"{w:>5}x{h:<4} {flops / 1e9:8.2f} {1e3 * seconds:9.1f} {rate:8.1f} {rate / anchor:9.2f} {ort}")
    training_step(recipe, args.samples, args.repeats, anchor)


def training_step(recipe, samples: int, repeats: int, anchor: float) -> None:
    """One optimiser step of the recipe's batch of crops, as the trainer takes it."""
    import math
    import statistics

    from optisim.train.loop import masked_l1

    torch.manual_seed(0)
    model = DepthNet(recipe.model).train()
    optimizer = torch.optim.AdamW(model.parameters(), lr=recipe.optim.lr)
    h, w = recipe.data.crop or (180, 320)
    rng = np.random.default_rng(1)
    x = torch.from_numpy(rng.poisson(0.3, (recipe.batch_size, recipe.model.in_channels, h, w)).astype(np.float32))
    depth = torch.from_numpy(rng.uniform(0.5, 3.0, (recipe.batch_size, 1, h, w)).astype(np.float32))
    valid = torch.ones_like(depth, dtype=torch.bool)

    def step() -> None:
        loss, _ = masked_l1(model(x), depth, valid)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    with FlopCounterMode(display=False) as counter:
        step()
    flops = counter.get_total_flops()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        step()
        times.append(time.perf_counter() - start)
    seconds = statistics.median(times)
    steps = math.ceil(samples / recipe.batch_size)
    print(f"training step, batch {recipe.batch_size} x {h}x{w}: {flops / 1e9:.1f} GFLOPs, {seconds:.2f} s "
          f"(median of {repeats}), {flops / seconds / 1e9:.1f} GFLOP/s ({flops / seconds / 1e9 / anchor:.2f} of "
          f"the anchor); {recipe.epochs} epochs of {samples} samples ({steps} steps each): "
          f"{recipe.epochs * steps * seconds / 60:.0f} min of steps")


if __name__ == "__main__":
    main()
