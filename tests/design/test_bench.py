"""The aperture benchmark and the demo, end to end on the smallest settings."""

from __future__ import annotations

import csv
import dataclasses
import json
import pathlib
import re
import shutil
import subprocess

import numpy as np
import pytest

from conftest import assert_one_line_error
from optisim.apertures import load_aperture

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def own_mask(tmp_path_factory):
    """A user's design: a ring-free 'V' opening, symmetric left-right."""
    path = tmp_path_factory.mktemp("masks") / "vee.svg"
    path.write_text('<svg xmlns="http://www.w3.org/2000/svg" viewBox="-4.5 -4.5 9 9" width="9mm" height="9mm">'
                    '<circle r="4.5" fill="black"/>'
                    '<polygon points="-3,-2.5 -1.8,-2.5 0,1.5 1.8,-2.5 3,-2.5 0.6,3 -0.6,3" fill="white"/></svg>')
    return path


@pytest.fixture(scope="module")
def bench(tmp_path_factory, own_mask):
    """A tiny benchmark: a built-in and a user's SVG at two focus distances."""
    from conftest import CliResult
    from optisim.cli import main

    out = tmp_path_factory.mktemp("bench") / "report"
    code = main(["bench", "apertures", "--apertures", f"w,{own_mask}", "--focus", "0.5,0.75", "--out", str(out),
                 "--tiny", "--export-winner", str(out / "winner.stl")])
    return out, CliResult(code, "", "")


@pytest.mark.slow
def test_report_holds_every_configuration(bench):
    out, result = bench
    assert result.code == 0
    with open(out / "results.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert sorted((r["aperture"], float(r["focus_m"])) for r in rows) == [
        ("vee", 0.5), ("vee", 0.75), ("w", 0.5), ("w", 0.75)]
    for row in rows:
        assert float(row["l1_cm"]) > 0 and float(row["discriminability_mean"]) > 0
        low, high = (float(v) for v in row["l1_interval_cm"].strip("[]").split(","))
        assert low <= float(row["l1_cm"]) <= high and int(row["seeds"]) == 2
    # ranks are within a focus distance: 1, or 2 when the other mask is separated as better
    for focus in ("0.5", "0.75"):
        assert sorted(int(r["rank"]) for r in rows if r["focus_m"] == focus) in ([1, 1], [1, 2])
    md = (out / "report.md").read_text()
    for name in ("psf_montage_w.png", "psf_montage_vee.png", "error_vs_distance.png", "blur_sensitivity.png",
                 "criteria.png"):
        assert (out / name).is_file() and name in md
    results = json.loads((out / "results.json").read_text())
    assert {r["aperture"] for r in results} == {"w", "vee"}
    assert all(r["learned"]["by_object_distance"] for r in results)
    assert all(np.asarray(r["learned"]["errors_m"]).shape == (2, 2) for r in results)  # seeds x samples
    assert "At Z_f = 0.5 m (2 samples x 2 seeds):" in md and ("Separated at 95 %" in md or "Cannot be separated" in md)
    assert "the seeds' effects pooled over 2 configuration(s)" in md
    # results.json holds the report's intervals, the box's and each scene's
    by_key = {(r["aperture"], r["focus_distance"]): r["learned"] for r in results}
    for row in rows:
        learned = by_key[row["aperture"], float(row["focus_m"])]
        for there, column in ((learned, "l1_interval_cm"), (learned["scenes"]["clutter_eval"],
                                                            "clutter_eval_l1_interval_cm")):
            assert row[column] == f"[{100 * there['l1_low_m']:.1f}, {100 * there['l1_high_m']:.1f}]"
    # the further scene: its own L1, interval and rank per configuration, and its own tests
    for row in rows:
        low, high = (float(v) for v in row["clutter_eval_l1_interval_cm"].strip("[]").split(","))
        assert low <= float(row["clutter_eval_l1_cm"]) <= high and int(row["clutter_eval_rank"]) >= 1
    assert all(np.asarray(r["learned"]["scenes"]["clutter_eval"]["errors_m"]).shape == (2, 2) for r in results)
    assert "At Z_f = 0.75 m on clutter_eval (2 samples x 2 seeds):" in md
    # the winner went straight to a printable STL
    import trimesh

    mesh = trimesh.load(out / "winner.stl")
    assert mesh.is_watertight and mesh.volume > 0


@pytest.mark.slow
def test_the_error_by_depth_holds_each_seeds_error(bench):
    """Where a scene's error lies: its bins of true depth, weighted by their pixels, give
    back each seed's L1 over the whole scene as its evaluation measured it, on the box and
    on the further scene; and the report draws them."""
    from optisim.design.run import config_name

    out = bench[0]
    assert "error_by_depth.png" in (out / "report.md").read_text() and (out / "error_by_depth.png").is_file()
    for r in json.loads((out / "results.json").read_text()):
        folder = out / "configs" / config_name(load_aperture(r["aperture_source"]), r["focus_distance"])
        runs, datasets = r["learned"]["runs"], r["learned"]["datasets"]
        for profile, data in ((r["learned"]["by_depth"], datasets["benchmark"]),
                              (r["learned"]["scenes"]["clutter_eval"]["by_depth"], datasets["scene_clutter_eval"])):
            evals = [f"eval_{data}_{run}" for run in runs]
            pixels = np.array([row["pixels"] for row in profile], dtype=np.float64)
            assert len(profile) > 1
            biases = []
            for seed, name in enumerate(evals):
                metrics = json.loads((folder / name / "metrics.json").read_text())
                by_seed = np.array([row["l1_by_seed_m"][seed] for row in profile])
                assert pixels.sum() == metrics["pixels"]
                assert (by_seed * pixels).sum() / pixels.sum() == pytest.approx(metrics["l1_m"], rel=1e-9)
                biases.append(metrics["bias_m"])
            assert all(row["l1_m"] == pytest.approx(np.mean(row["l1_by_seed_m"])) for row in profile)
            # the bins' signed errors give back the seeds' mean bias over the whole scene,
            # and no bin's mean signed error exceeds its mean absolute one
            bias = np.array([row["bias_m"] for row in profile])
            assert (bias * pixels).sum() / pixels.sum() == pytest.approx(np.mean(biases), rel=1e-9, abs=1e-12)
            assert np.all(np.abs(bias) <= np.array([row["l1_m"] for row in profile]) + 1e-12)
            assert np.any(bias != 0)


def dataset(work: pathlib.Path, stem: str) -> pathlib.Path:
    """A configuration's one dataset of that stem (its folder name ends in its recipe's hash)."""
    (folder,) = work.glob(f"{stem}-*")
    return folder


@pytest.mark.slow
def test_settings_of_another_size_build_beside_the_cached_ones(bench, monkeypatch, tmp_path):
    """A benchmark folder takes a rerun whose rendered sets differ (--quick and --medium
    into one --out, a set grown): the new set is built beside the old, which stays, and
    the networks trained on the unchanged training set are taken up."""
    import optisim.train.loop as loop
    from optisim.design.run import BenchSettings, run_benchmark
    from optisim.factory.executors import LocalExecutor

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    (before,) = work.glob("benchmark-*")
    calls = []
    real = loop.train_model
    monkeypatch.setattr(loop, "train_model", lambda *a, **k: calls.append(k.get("resume")) or real(*a, **k))
    settings = dataclasses.replace(BenchSettings.tiny(), eval_sets=("samples=3", "shard_size=3",
                                                                    "scenes.distances=[0.8,1.2,1.6]"))
    with LocalExecutor(1) as pool:
        (result,) = run_benchmark(settings, ["w"], [0.5], out, pool, progress=False)
    assert calls == [True, True]  # both seeds taken up, none trained again
    assert np.asarray(result["learned"]["errors_m"]).shape == (2, 3)
    grown = work / result["learned"]["datasets"]["benchmark"]
    assert grown != before and sorted(work.glob("benchmark-*")) == sorted([before, grown])
    assert (before / "manifest.json").is_file()  # the earlier set is left as it was


@pytest.mark.slow
def test_runs_of_other_training_settings_are_kept_beside_the_cached_ones(bench, monkeypatch, tmp_path):
    """Switching training settings in one --out (--quick then --medium then --quick) trains
    the new settings' networks beside the cached ones and writes their result beside the
    cached one; on the way back the cached result is taken up as it was, its networks
    neither trained nor evaluated again."""
    import optisim.train.loop as loop
    from optisim.design.run import BenchSettings, run_benchmark
    from optisim.factory.executors import LocalExecutor

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    first = sorted(work.glob("run_seed*"))
    stamps = [(p / "checkpoint.safetensors").stat().st_mtime_ns for p in first]
    (cached,) = work.glob("result-*.json")
    before = cached.read_bytes()
    calls = []
    real = loop.train_model
    monkeypatch.setattr(loop, "train_model", lambda *a, **k: calls.append(bool(k.get("resume"))) or real(*a, **k))
    tiny = BenchSettings.tiny()
    longer = dataclasses.replace(tiny, train_config_sets=("epochs=2", "bn_batches=1"))
    with LocalExecutor(1) as pool:
        (other,) = run_benchmark(longer, ["w"], [0.5], out, pool, progress=False)
        assert calls == [False, False]  # two seeds trained afresh
        assert sorted(work.glob("run_seed*")) == sorted([*first, *(work / r for r in other["learned"]["runs"])])
        assert sorted(work.glob("result-*.json")) == sorted([cached, work / f"result-{other['key'][:8]}.json"])
        assert cached.read_bytes() == before  # the first settings' result stays as it was
        (back,) = run_benchmark(tiny, ["w"], [0.5], out, pool, progress=False)
    assert back["cached"] and calls == [False, False]  # nothing trained, nothing resumed
    assert back["learned"]["errors_m"] == json.loads(before)["learned"]["errors_m"]
    assert [work / r for r in back["learned"]["runs"]] == first
    assert [(p / "checkpoint.safetensors").stat().st_mtime_ns for p in first] == stamps


def vee_folder(bench) -> str:
    """The user's mask's configuration folder at 0.5 m: its name and the start of its sha256."""
    (folder,) = [p.name for p in (bench[0] / "configs").glob("vee-*_zf0.50")]
    return folder


def test_masks_of_one_name_get_folders_of_their_own(tmp_path):
    # every design writes DIR/mask.svg: two designs benchmarked into one folder must not meet
    from optisim.design.run import config_name

    first, second = tmp_path / "a" / "mask.svg", tmp_path / "b" / "mask.svg"
    for path, width in ((first, 2), (second, 3)):
        path.parent.mkdir()
        path.write_text('<svg xmlns="http://www.w3.org/2000/svg" viewBox="-4.5 -4.5 9 9" width="9mm" '
                        f'height="9mm"><rect x="-1" y="-1" width="{width}" height="2" fill="white"/></svg>')
    names = [config_name(load_aperture(p), 0.5) for p in (first, second)]
    assert names[0] != names[1] and all(n.startswith("mask-") and n.endswith("_zf0.50") for n in names)
    (tmp_path / "c").mkdir()
    copy = tmp_path / "c" / "mask.svg"
    copy.write_bytes(first.read_bytes())
    assert config_name(load_aperture(copy), 0.5) == names[0]  # the same mask: the same folder, its cache
    assert config_name(load_aperture("w"), 0.5) == "w_zf0.50"


def test_two_designs_of_one_name_share_a_benchmark(tmp_path):
    # each design's mask.svg keeps a label of its own in the report; the same mask twice is refused
    from optisim.design.run import BenchSettings, run_benchmark
    from optisim.errors import OptisimError

    paths = []
    for folder, width in (("a", 2), ("b", 3), ("c", 2)):
        path = tmp_path / folder / "mask.svg"
        path.parent.mkdir()
        path.write_text('<svg xmlns="http://www.w3.org/2000/svg" viewBox="-4.5 -4.5 9 9" width="9mm" '
                        f'height="9mm"><rect x="-1" y="-1" width="{width}" height="2" fill="white"/></svg>')
        paths.append(str(path))
    (tmp_path / "w.svg").write_bytes(pathlib.Path(load_aperture("pinhole").source).read_bytes())

    class Recorder:  # stands in for the executor: one result per task, in order
        def run(self, fn, tasks, on_done):
            return [{"aperture": load_aperture(a).name, "aperture_source": a, "focus_distance": f}
                    for _, a, f, _ in tasks]

    settings = BenchSettings.tiny()
    results = run_benchmark(settings, ["w", *paths[:2], str(tmp_path / "w.svg")], [0.5, 0.75], tmp_path / "out",
                            Recorder(), progress=False)
    sha = {p: load_aperture(p).sha256[:8] for p in paths}
    assert [(r["aperture"], r["focus_distance"]) for r in results] == [
        ("w", 0.5), ("w", 0.75), (f"mask-{sha[paths[0]]}", 0.5), (f"mask-{sha[paths[0]]}", 0.75),
        (f"mask-{sha[paths[1]]}", 0.5), (f"mask-{sha[paths[1]]}", 0.75),
        (f"w-{load_aperture(tmp_path / 'w.svg').sha256[:8]}", 0.5),
        (f"w-{load_aperture(tmp_path / 'w.svg').sha256[:8]}", 0.75)]  # a file named w is not the built-in
    assert all(r["aperture_source"] == a for r, a in zip(results[::2], ["w", *paths[:2]]))
    one = run_benchmark(settings, [paths[0]], [0.5], tmp_path / "out", Recorder(), progress=False)
    assert one[0]["aperture"] == "mask"  # alone, a design keeps its name
    with pytest.raises(OptisimError, match="the same mask was given twice"):
        run_benchmark(settings, [paths[0], paths[2]], [0.5], tmp_path / "out", Recorder(), progress=False)


@pytest.mark.slow
def test_every_mask_sees_the_same_scenes(bench):
    """Paired tests need the same scenes through every mask: the box and the clutter
    samples' depth maps are the same whatever the aperture."""
    from optisim.factory.dataset import EventDepthDataset

    configs = bench[0] / "configs"
    for folder in ("benchmark", "scene_clutter_eval"):
        a, b = (EventDepthDataset(dataset(configs / name, folder)) for name in ("w_zf0.50", vee_folder(bench)))
        assert len(a) == len(b) == 2
        for i in range(len(a)):
            assert np.array_equal(a[i]["depth"], b[i]["depth"]) and a[i]["depth"].std() > 0
        assert not np.array_equal(a[0]["event_frame"], b[0]["event_frame"])  # through different masks


@pytest.mark.slow
def test_a_rerun_with_another_scene_reuses_the_trained_networks(bench, monkeypatch, tmp_path):
    """A configuration recomputed for a new scene takes up its finished training runs
    instead of training them again, and adds the scene's errors."""
    import dataclasses

    import optisim.train.loop as loop
    from optisim.design.run import BenchScene, BenchSettings, run_benchmark, run_folder
    from optisim.factory.executors import LocalExecutor

    from optisim.train.config import load_train_config

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    config = load_train_config("quick", [*BenchSettings.tiny().train_config_sets, "seed=0"])
    train = dataset(work, "train")
    run = work / run_folder(config, train)
    assert loop.can_resume(run, config, train)
    assert not loop.can_resume(run, dataclasses.replace(config, epochs=2), train)
    assert not loop.can_resume(run, config, dataset(work, "benchmark"))  # another dataset
    checkpoints = sorted((out / "configs" / "w_zf0.50").glob("run*/checkpoint.safetensors"))
    assert len(checkpoints) == 2
    before = [p.stat().st_mtime_ns for p in checkpoints]
    calls = []
    real = loop.train_model
    monkeypatch.setattr(loop, "train_model", lambda *a, **k: calls.append(k.get("resume")) or real(*a, **k))
    settings = dataclasses.replace(BenchSettings.tiny(), scenes=(BenchScene("edges_eval", ("samples=2", "shard_size=2")),))
    with LocalExecutor(1) as pool:
        (result,) = run_benchmark(settings, ["w"], [0.5], out, pool, progress=False)
    assert calls == [True, True]
    assert [p.stat().st_mtime_ns for p in checkpoints] == before
    assert np.asarray(result["learned"]["scenes"]["edges_eval"]["errors_m"]).shape == (2, 2)
    assert list(result["learned"]["scenes"]) == ["edges_eval"]


@pytest.mark.slow
def test_a_larger_scene_set_holds_the_smaller_one_and_reuses_the_networks(bench, cli, monkeypatch, tmp_path):
    """--scene-samples grows the further sets: the first scenes are the cached set's own
    (seeded by their index), the new ones are new scenes, and no network trains again."""
    from optisim.factory.dataset import EventDepthDataset
    import optisim.train.loop as loop

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    calls = []
    real = loop.train_model
    monkeypatch.setattr(loop, "train_model", lambda *a, **k: calls.append(k.get("resume")) or real(*a, **k))
    result = cli("bench", "apertures", "--apertures", "w", "--focus", "0.5", "--out", out, "--tiny",
                 "--workers", "1", "--scene-samples", "3")  # in this process, where the patch applies
    assert result.code == 0, result.err
    assert calls == [True, True]  # both seeds taken up, none trained again
    work = out / "configs" / "w_zf0.50"
    small, large = sorted(work.glob("scene_clutter_eval-*"), key=lambda p: len(EventDepthDataset(p)))
    a, b = EventDepthDataset(small), EventDepthDataset(large)
    assert (len(a), len(b)) == (2, 3)
    for i in range(2):
        assert np.array_equal(a[i]["depth"], b[i]["depth"])
        assert np.array_equal(a[i]["event_frame"], b[i]["event_frame"])
    assert not any(np.array_equal(b[2]["depth"], b[i]["depth"]) for i in range(2))
    (row,) = json.loads((out / "results.json").read_text())
    assert np.asarray(row["learned"]["scenes"]["clutter_eval"]["errors_m"]).shape == (2, 3)


@pytest.mark.slow
def test_a_rerun_takes_up_the_evaluations_of_the_same_checkpoint_and_data(bench, monkeypatch, tmp_path):
    """An evaluation is kept with the checkpoint's and the data's sha256: a configuration
    computed again evaluates only what changed."""
    import importlib

    from optisim.design.run import BenchSettings, learned_error

    ev = importlib.import_module("optisim.train.evaluate")  # the module, not the function the package exports

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    before = learned_error(BenchSettings.tiny(), "w", 0.5, work)
    calls = []
    real = ev.evaluate
    monkeypatch.setattr(ev, "evaluate", lambda run, data, *a, **k: calls.append(data.name) or real(run, data, *a, **k))
    assert learned_error(BenchSettings.tiny(), "w", 0.5, work)["errors_m"] == before["errors_m"]
    assert calls == []  # every seed's box and clutter evaluations taken up
    (stale,) = work.glob("eval_scene_clutter_eval-*_run_seed1-*/metrics.json")
    stale.write_text(stale.read_text().replace('"checkpoint_sha256": "', '"checkpoint_sha256": "0'))
    (drawn,) = work.glob("eval_benchmark-*_run_seed0-*/samples.png")
    drawn.unlink()  # the first seed's box evaluation draws figures: without them it is drawn again
    again = learned_error(BenchSettings.tiny(), "w", 0.5, work)
    assert sorted(calls) == sorted([dataset(work, "benchmark").name, dataset(work, "scene_clutter_eval").name])
    assert again["scenes"]["clutter_eval"]["errors_m"] == before["scenes"]["clutter_eval"]["errors_m"]
    assert drawn.is_file()


@pytest.mark.slow
def test_a_cached_rerun_recomputes_nothing(bench, cli, monkeypatch, tmp_path):
    out = tmp_path / "again"
    shutil.copytree(bench[0], out)  # the rerun rewrites the report: leave the module's alone
    import optisim.design.run as run

    def forbidden(*args, **kwargs):
        raise AssertionError("a cached configuration was recomputed")

    monkeypatch.setattr(run, "psfs_and_criteria", forbidden)
    monkeypatch.setattr(run, "learned_error", forbidden)
    result = cli("bench", "apertures", "--apertures", "w", "--focus", "0.5,0.75", "--out", out, "--tiny",
                 "--workers", "1")  # in this process, where the patches apply
    assert result.code == 0, result.err
    assert "computed 0 of 2 configurations" in result.out


@pytest.mark.slow
def test_a_result_of_the_former_single_file_is_taken_up(bench, cli, monkeypatch, tmp_path):
    """A folder from before results were named by their key (one ``result.json`` and
    ``psfs.npz`` per configuration) is read where the key matches, its PSFs drawn, and
    left as it was."""
    out = tmp_path / "former"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    import optisim.design.run as run

    (found,) = work.glob("result-*.json")
    for named, former in zip(run.cache_files(work, json.loads(found.read_text())["key"]), ("result.json", "psfs.npz")):
        named.rename(work / former)
    (out / "psf_montage_w.png").unlink()  # the report draws it again from the former PSFs' file
    stamp = (work / "result.json").stat().st_mtime_ns

    def forbidden(*args, **kwargs):
        raise AssertionError("a cached configuration was recomputed")

    monkeypatch.setattr(run, "psfs_and_criteria", forbidden)
    monkeypatch.setattr(run, "learned_error", forbidden)
    done = cli("bench", "apertures", "--apertures", "w", "--focus", "0.5", "--out", out, "--tiny", "--workers", "1")
    assert done.code == 0, done.err
    assert "computed 0 of 1 configurations" in done.out
    assert (out / "psf_montage_w.png").is_file() and not list(work.glob("result-*.json"))
    assert (work / "result.json").stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_a_configuration_another_run_computes_is_waited_for_and_taken_up(bench, monkeypatch, tmp_path, capsys):
    """Two benchmarks into one --out never compute one configuration at once: the second
    waits for the first's lock on it and then reads the result the first wrote, training
    nothing itself."""
    import os
    import sys
    import time

    import optisim.design.run as run

    out = tmp_path / "shared"
    shutil.copytree(bench[0], out)
    work = out / "configs" / "w_zf0.50"
    (found,) = work.glob("result-*.json")
    aside = found.rename(tmp_path / "computing.json")  # the other run has not written it yet
    other = subprocess.Popen(
        [sys.executable, "-c", "import os, sys, time\nfrom optisim.io import held\nwith held(sys.argv[1]):\n"
         "    print('holding', flush=True)\n    time.sleep(1.0)\n    os.rename(sys.argv[2], sys.argv[3])\n",
         str(work), str(aside), str(found)],
        stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(pathlib.Path(run.__file__).parents[2])})
    assert other.stdout.readline().strip() == "holding"

    def forbidden(*args, **kwargs):
        raise AssertionError("a configuration another run computes was computed again")

    monkeypatch.setattr(run, "psfs_and_criteria", forbidden)
    monkeypatch.setattr(run, "learned_error", forbidden)
    start = time.monotonic()
    result = run.run_config(run.BenchSettings.tiny(), "w", 0.5, str(out))
    assert other.wait(timeout=30) == 0
    assert result["cached"] and time.monotonic() - start > 0.8
    assert f"another optisim run (pid {other.pid}" in capsys.readouterr().err
    assert not (out / "configs" / ".w_zf0.50.optisim-lock").exists()


@pytest.mark.slow
@pytest.mark.skipif(CHROMIUM is None, reason="needs Debian's chromium (./setup.sh --test installs it)")
def test_html_report_opens_in_a_real_browser(bench, tmp_path):
    out, _ = bench
    page = (out / "report.html").as_uri()
    dom = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'a'}", "--dump-dom", page],
                         capture_output=True, text=True, timeout=120).stdout
    loaded, total = (int(v) for v in dom.split('data-images="')[1].split('"')[0].split("/"))
    assert total >= 5 and loaded == total  # every figure decoded
    shot = tmp_path / "shot.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'b'}", "--window-size=1280,2400",
                    f"--screenshot={shot}", page], capture_output=True, timeout=120, check=True)
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("L"), dtype=float)
    assert pixels.shape[1] == 1280
    assert pixels.std() > 20 and (pixels < 128).mean() > 0.02  # text and figures, not a blank page


@pytest.mark.slow
def test_demo_runs_end_to_end(cli, tmp_path):
    out = tmp_path / "demo"
    result = cli("demo", "--out", out, "--tiny", "--workers", "1")
    assert result.code == 0, result.err
    assert f"report: {out / 'report.html'}" in result.out
    headline = [line for line in result.out.splitlines() if line.startswith("demo: L1 ")]
    assert headline and "cm for predicting the mean training depth" in headline[0]
    for name in ("psf_bank/bank.json", "psf_bank/contact_sheet.png", "training_samples.png",
                 "benchmark_samples.png", "error_vs_distance.png", "report.md"):
        assert (out / name).is_file(), name
    links = re.findall(r"!\[[^\]]*\]\(([^)]+)\)", (out / "report.md").read_text())
    assert {"psf_contact_sheet.png", "loss_curve.png", "eval_samples.png"} <= set(links)
    assert [link for link in links if not (out / link).is_file()] == []
    html = (out / "report.html").read_text()
    assert html.count("data:image/png;base64,") >= 8


def test_bad_bench_input_is_one_line(cli, tmp_path):
    assert_one_line_error(cli("bench", "apertures", "--apertures", "w,hexagon", "--out", tmp_path / "r"), "hexagon")
    assert_one_line_error(cli("bench", "apertures", "--focus", "0.01", "--out", tmp_path / "r"), "focus")
    assert_one_line_error(cli("bench", "apertures", "--focus", "near", "--out", tmp_path / "r"), "--focus")
    assert_one_line_error(cli("bench", "apertures", "--seeds", "0", "--out", tmp_path / "r"), "--seeds")
    assert_one_line_error(cli("bench", "apertures", "--scene-samples", "0", "--out", tmp_path / "r"),
                          "--scene-samples")
    assert_one_line_error(cli("bench", "apertures", "--quick", "--scene-samples", "64", "--out", tmp_path / "r"),
                          "no further scene")
    assert_one_line_error(cli("bench", "apertures", "--medium", "--scene-samples", "30000", "--out",
                              tmp_path / "r"), "--allow-large")
    assert not (tmp_path / "r").exists()


def test_a_benchmark_beyond_the_training_limit_is_refused_before_any_work(cli, tmp_path, monkeypatch):
    from optisim.cli._checks import LIMITS
    from optisim.design.run import BenchSettings

    # the full settings' six masks at three focus distances: 18 x 3 seeds x 2000 samples x 40 epochs
    full = BenchSettings()
    assert full.training_passes() == full.seeds * 2000 * 40
    result = cli("bench", "apertures", "--out", tmp_path / "r")
    assert_one_line_error(result, f"{18 * full.training_passes()} training sample passes", "--allow-large")
    more = cli("bench", "apertures", "--medium", "--seeds", "40", "--focus", "0.5", "--out", tmp_path / "r")
    assert_one_line_error(more, "6 configuration(s) x 40 seed(s)", "--allow-large")
    design = cli("design", "aperture", "--bench", "medium", "--seeds", "40", "--out", tmp_path / "d")
    assert_one_line_error(design, "7 configuration(s) x 40 seed(s)", "--allow-large")
    assert not (tmp_path / "r").exists() and not (tmp_path / "d").exists()
    # the sizes the README times stay inside it: the quick six at three focus distances, the medium seven at one
    limit = LIMITS["bench_training"].default
    assert 18 * BenchSettings.quick().training_passes() <= limit
    assert 7 * dataclasses.replace(BenchSettings.medium(), seeds=3).training_passes() <= limit


@pytest.mark.slow
def test_the_training_limit_counts_only_what_a_run_computes(bench, cli, monkeypatch, tmp_path):
    """A rerun over cached configurations trains nothing, so the limit does not refuse it;
    one configuration more is counted alone."""
    import optisim.cli._checks as checks
    from optisim.design.run import BenchSettings

    out = tmp_path / "again"
    shutil.copytree(bench[0], out)
    one = BenchSettings.tiny().training_passes()
    monkeypatch.setitem(checks.LIMITS, "bench_training", dataclasses.replace(checks.LIMITS["bench_training"],
                                                                          default=one - 1))
    rerun = cli("bench", "apertures", "--tiny", "--apertures", "w", "--focus", "0.5,0.75", "--out", out)
    assert rerun.code == 0 and "computed 0 of 2 configurations" in rerun.out
    more = cli("bench", "apertures", "--tiny", "--apertures", "w,open", "--focus", "0.5,0.75", "--out", out)
    assert_one_line_error(more, "2 configuration(s) x 2 seed(s)", f"{2 * one} training sample passes", "--allow-large")
    assert not list((out / "configs").glob("open_*"))


def test_the_learned_sensor_samples_the_psf_at_the_cameras_own_pitch_or_binned():
    """``crop`` gives every learned recipe the camera's pitch (its own, for a calibrated
    camera) on the same 320 x 180 pixels; ``small`` keeps the binned sensor, 4x the full
    pitch; the two are cached apart."""
    from optisim.config import CameraConfig, SensorConfig
    from optisim.design.run import BenchSettings, config_key, learned_overrides
    from optisim.errors import OptisimError
    from optisim.factory.recipe import load_recipe

    medium = BenchSettings.medium()
    odd = dataclasses.replace(CameraConfig.preset("full"), sensor=SensorConfig(1280, 720, 9e-6))
    for settings, pitch in ((medium, 19.44e-6), (dataclasses.replace(medium, learned_sensor="crop"), 4.86e-6),
                            (dataclasses.replace(medium, learned_sensor="crop", camera=odd), 9e-6)):
        common = learned_overrides(settings, "w", 0.5)
        recipes = [(settings.train_recipe, settings.train_sets), (settings.eval_recipe, settings.eval_sets),
                   *((scene.recipe, scene.sets) for scene in settings.scenes)]
        for name, sets in recipes:
            sensor = load_recipe(name, [*common, *sets]).camera.sensor
            assert (sensor.width, sensor.height) == (320, 180)
            assert sensor.pixel_pitch == pytest.approx(pitch, rel=1e-12)
    crop = dataclasses.replace(medium, learned_sensor="crop")
    w = load_aperture("w")
    assert config_key(medium, w, 0.5) != config_key(crop, w, 0.5)
    with pytest.raises(OptisimError, match="small, crop"):
        learned_overrides(dataclasses.replace(medium, learned_sensor="full"), "w", 0.5)


@pytest.mark.slow
def test_a_crop_benchmark_renders_and_trains_at_the_cameras_pitch(cli, tmp_path):
    out = tmp_path / "crop"
    result = cli("bench", "apertures", "--tiny", "--apertures", "w", "--focus", "0.5", "--seeds", "1",
                 "--learned-sensor", "crop", "--out", out)
    assert result.code == 0, result.err
    (r,) = json.loads((out / "results.json").read_text())
    work = out / "configs" / "w_zf0.50"
    for folder in r["learned"]["datasets"].values():
        camera = json.loads((work / folder / "manifest.json").read_text())["camera"]
        assert camera["sensor"] == {"width": 320, "height": 180, "pixel_pitch": 4.86e-06}
    assert "at its own pitch" in (out / "report.md").read_text()
    assert_one_line_error(cli("bench", "apertures", "--tiny", "--learned-sensor", "full", "--out", tmp_path / "x"),
                          "--learned-sensor")


def test_a_partial_seed_run_is_removed_and_nothing_else(tmp_path):
    """An interrupted benchmark's training run (its run record, or an empty folder) is
    removed before the seed trains again; a folder of anything else is refused intact."""
    from optisim.design.run import remove_partial_run
    from optisim.errors import OptisimError
    from optisim.train.checkpoint import RUN, RUN_FORMAT

    partial = tmp_path / "run"
    partial.mkdir()
    (partial / RUN).write_text(json.dumps({"format": RUN_FORMAT}))
    (partial / "checkpoint.safetensors").write_bytes(b"weights")
    remove_partial_run(partial)
    assert not partial.exists()
    (tmp_path / "empty").mkdir()
    remove_partial_run(tmp_path / "empty")
    assert not (tmp_path / "empty").exists()
    theirs = tmp_path / "run_seed1"
    theirs.mkdir()
    (theirs / "notes.txt").write_text("the user's")
    (theirs / RUN).write_text("not json")
    with pytest.raises(OptisimError, match="not a training run"):
        remove_partial_run(theirs)
    assert (theirs / "notes.txt").read_text() == "the user's"


def test_the_small_runs_train_on_the_layouts_their_figures_were_measured_with():
    """The quick benchmark, the demo and the design optimiser learn from a hundred-odd
    samples on the former few large shapes; planar_wall's many smaller shapes were
    measured with its 2000 samples. Both must stay what the README says."""
    from optisim.design import optimise
    from optisim.design.demo import demo_settings
    from optisim.design.run import BenchSettings
    from optisim.factory.recipe import LayoutConfig, load_recipe

    def shapes(layout):
        return layout.shapes_min, layout.shapes_max, layout.size_min, layout.size_max

    few_large = shapes(LayoutConfig(shapes_min=1, shapes_max=6, size_min=0.1, size_max=0.9))
    for settings in (BenchSettings.quick(), BenchSettings.tiny(), demo_settings(tiny=False)):
        assert shapes(load_recipe(settings.train_recipe, list(settings.train_sets)).layout) == few_large
    assert shapes(optimise.wall_recipe(optimise.DesignSettings()).layout) == few_large
    assert shapes(load_recipe("planar_wall").layout) != few_large


def test_the_medium_settings_are_the_quick_ones_scaled_up_on_the_whole_rendered_sets():
    """--medium is the CPU setting the README's separated ranking was measured with: more
    training samples and epochs than --quick on the same layouts, evaluated on every sample
    of the rendered sets."""
    from optisim.cli import build_parser
    from optisim.cli.bench import bench_settings
    from optisim.design.run import BenchSettings, sweep_distances
    from optisim.factory.recipe import load_recipe
    from optisim.train.config import load_train_config

    quick, medium = BenchSettings.quick(), BenchSettings.medium()
    args = build_parser().parse_args(["bench", "apertures", "--medium", "--out", "x"])
    assert bench_settings(args) == medium
    q_train, m_train = (load_recipe(s.train_recipe, list(s.train_sets)) for s in (quick, medium))
    assert m_train.samples >= 4 * q_train.samples and m_train.layout == q_train.layout
    assert m_train.bank.depth_count * m_train.bank.phases > q_train.bank.depth_count * q_train.bank.phases
    q_cfg, m_cfg = (load_train_config(s.train_config, list(s.train_config_sets)) for s in (quick, medium))
    assert m_cfg.epochs > q_cfg.epochs and m_cfg.model == q_cfg.model
    # each network's batch norm is estimated over a whole pass of its training set
    assert all(c.bn_batches * c.batch_size >= t.samples for c, t in ((q_cfg, q_train), (m_cfg, m_train)))
    # the whole rendered sets: the box at every distance in both motion phases, every
    # scene beyond it (the quick run has no time for those)
    box = load_recipe(medium.eval_recipe, list(medium.eval_sets))
    distances = box.scenes.distances
    assert box.samples == 2 * len(distances) == 2 * len(set(distances))
    assert sorted(sweep_distances(medium.eval_recipe, medium.eval_sets)[1]) == sorted(2 * list(distances))
    assert medium.seeds == quick.seeds == 2
    full = {s.recipe: load_recipe(s.recipe).samples for s in BenchSettings().scenes}
    assert list(full) == ["clutter_eval", "edges_eval"] and quick.scenes == ()
    assert {s.recipe: load_recipe(s.recipe, list(s.sets)).samples for s in medium.scenes} == full


def test_bench_size_flags_exclude_each_other(cli):
    result = cli("bench", "apertures", "--quick", "--medium", "--out", "x")
    assert result.code == 2 and "not allowed with argument" in result.err


def test_the_report_names_the_pitch_of_the_camera_it_was_given(cli, tmp_path):
    # a calibrated camera of another sensor: the criteria are computed at its pitch, and the report says so
    camera = tmp_path / "cam.toml"
    camera.write_text('preset = "full"\n[sensor]\npixel_pitch = 9e-6\n')
    out = tmp_path / "r"
    result = cli("bench", "apertures", "--tiny", "--no-learned", "--apertures", "w", "--focus", "0.5",
                 "--camera", camera, "--out", out)
    assert result.code == 0, result.err
    report = (out / "report.md").read_text()
    assert "at the camera's 9 um pitch" in report and "4.86 um" not in report
