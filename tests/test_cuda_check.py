"""The prepared GPU check (benchmarks/cuda.py): its metric, and every stage on the CPU.

The script is what a session lent a GPU runs once, with minutes to spare, so it must work
the first time: ``--smoke`` runs each stage as the user's command at its smallest here.
"""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cuda.py"


def load_script():
    spec = importlib.util.spec_from_file_location("cuda_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_image_distance_measures_relative_differences():
    cuda = load_script()
    rng = np.random.default_rng(0)
    a = rng.uniform(0.5, 1.5, (64, 96, 3))
    assert cuda.image_distance(a, a) == {"mean_rel": 0.0, "block_l1_rel": 0.0}
    brighter = cuda.image_distance(a, 1.1 * a)
    assert brighter["mean_rel"] == pytest.approx(0.1) and brighter["block_l1_rel"] == pytest.approx(0.1)
    # pixel noise that averages out over 8 x 8 blocks counts little; a shifted image counts
    noisy = cuda.image_distance(a, a + rng.normal(0, 0.05, a.shape))
    assert noisy["block_l1_rel"] < 0.01 < cuda.image_distance(a, np.roll(a, 8, axis=1))["block_l1_rel"]


def test_a_failed_stage_anywhere_fails_the_report():
    cuda = load_script()
    assert not cuda.failed({"render": {"traced": {"llvm": {"ok": True}}}, "design": {"ok": True}})
    assert cuda.failed({"render": {"traced": {"llvm": {"ok": True}, "cuda": {"ok": False}}}})
    assert cuda.failed({"train": {"dataset": {"ok": False}}})


@pytest.mark.slow
def test_smoke_runs_every_stage_as_the_users_command(tmp_path):
    done = subprocess.run([sys.executable, str(SCRIPT), "--smoke", "--out", str(tmp_path / "out"),
                           "--work", str(tmp_path / "work")], capture_output=True, text=True, timeout=600,
                          cwd=SCRIPT.parents[1])
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = json.loads((tmp_path / "out" / "cuda.json").read_text())
    assert report["smoke"] and "mitsuba" in report["doctor"]
    for renderer in ("traced", "layered"):
        row = report["render"][renderer]
        assert row["llvm"]["ok"] and row["cuda"]["ok"]
        # --smoke renders the "cuda" row on llvm with the same seed: the same image
        assert row["distance"] == {"mean_rel": 0.0, "block_l1_rel": 0.0}
    train = report["train"]
    assert train["dataset"]["ok"] and train["dataset"]["samples"] == 8
    for name in ("cpu_fp32", "cuda_fp32", "cuda_bf16"):
        assert train[name]["ok"] and train[name]["epochs"] == 1 and 0 < train[name]["train_l1_m"] < 3.0
    assert train["cpu_fp32"]["train_l1_m"] == train["cuda_fp32"]["train_l1_m"]  # the same device here
    design = report["design"]
    assert design["ok"] and design["steps"] == 8 and design["seconds_per_step"] > 0
    assert (tmp_path / "work" / "design" / "mask.svg").is_file()
    assert "$ optisim design aperture" in (tmp_path / "out" / "cuda.log").read_text()


def test_without_cuda_it_says_so_in_one_line(tmp_path):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has CUDA: the refusal is for machines without it")
    done = subprocess.run([sys.executable, str(SCRIPT), "--out", str(tmp_path / "out")], capture_output=True,
                          text=True, timeout=120, cwd=SCRIPT.parents[1])
    assert done.returncode == 1 and done.stderr.strip().splitlines() == [
        "no CUDA device: run with --smoke to check this script on the CPU"]
    assert not (tmp_path / "out" / "cuda.json").exists()
