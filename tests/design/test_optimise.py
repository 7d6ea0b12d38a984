"""Mask optimisation: the grid parameterisation, the projection onto printable masks, the
SVG that is read back exactly, and `optisim design aperture` end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import assert_one_line_error
from slicer import printed, sliced
from optisim.apertures import check_printability, load_aperture
from optisim.design import grid as mask_grid
from optisim.design import optimise


def test_allowed_cells_keep_a_rim_one_nozzle_wide():
    allowed = mask_grid.allowed_cells(13, 0.4)
    cell = 9 / 13
    edges = np.arange(14) * cell - 4.5
    for i, j in zip(*np.nonzero(allowed)):
        corners = np.hypot(*np.meshgrid(edges[j:j + 2], edges[i:i + 2]))
        assert corners.max() <= 4.5 - 0.4 + 1e-9
    disc_cells = np.pi * 4.1**2 / cell**2  # the cells of the shrunk disc's area: the whole cells are fewer
    assert allowed[6, 6] and not allowed[0, 0] and 0.7 * disc_cells < allowed.sum() < disc_cells


def test_the_start_is_the_initial_mask_with_logits_a_consistent_gradient_can_flip():
    settings = optimise.DesignSettings()
    start = mask_grid.initial_grid("w", 13, settings.nozzle_mm)  # a start with grey cells on its strokes
    logits = mask_grid.to_logits(start, settings.start_logit, np.random.default_rng(0))
    clear = np.abs(2 * start - 1) > 0.5  # cells the noise cannot flip: wholly open or opaque, mostly
    assert clear.sum() > 100 and np.array_equal((logits > 0)[clear], (start > 0.5)[clear])
    assert np.abs(logits).max() <= settings.start_logit + 0.5
    # Adam moves a logit by about lr_mask per step: a gradient that keeps its sign flips a
    # cell within a tenth of the steps (from +-3.9, 1600 steps changed one cell of the W)
    assert settings.start_logit / settings.lr_mask <= 0.1 * settings.steps


def test_projection_removes_corner_contacts_and_islands_and_the_svg_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(4)
    allowed = mask_grid.allowed_cells(13, 0.4)
    raw = rng.uniform(size=(13, 13))  # a random grid: full of contacts and islands
    assert not check_printability(_aperture(tmp_path / "raw.svg", (raw > 0.5) & allowed)).printable
    grid = mask_grid.project_printable(raw, allowed, raw, 0.15, mask_grid.disc_cells(13))
    aperture = _aperture(tmp_path / "projected.svg", grid)
    assert check_printability(aperture).printable
    assert aperture.open_fraction >= 0.15 - 1e-9
    # the raster of the SVG is the grid, cell for cell
    raster = aperture.raster(13 * 8)
    assert np.allclose(raster, np.kron(grid, np.ones((8, 8))), atol=1e-6)


def _aperture(path, grid):
    path.write_text(mask_grid.grid_svg(grid, path.stem, "test"))
    return load_aperture(path)


def test_soft_penalties_count_contacts_and_single_islands():
    t = torch.zeros(5, 5, dtype=torch.float64)
    t[1, 1] = t[2, 2] = 1.0  # one diagonal contact
    assert mask_grid.corner_contacts(t).item() == pytest.approx(1.0)
    ring = torch.ones(5, 5, dtype=torch.float64)
    ring[2, 2] = 0.0  # an opaque cell with four open neighbours
    assert mask_grid.single_islands(ring, torch.ones(5, 5, dtype=torch.float64)).item() == pytest.approx(1.0)


@pytest.mark.slow
def test_design_aperture_writes_a_printable_mask_and_its_pictures(cli, tmp_path):
    out = tmp_path / "design"
    result = cli("design", "aperture", "--focus", "0.5", "--depths", "0.45:2.5", "--out", out, "--tiny",
                 "--init", "levin", "--no-bench")
    assert result.code == 0, result.err
    assert "crosses focus" in result.out
    for name in ("mask.svg", "mask.stl", "loss_curve.png", "evolution.png", "design.json"):
        assert (out / name).is_file()
    aperture = load_aperture(out / "mask.svg")
    assert check_printability(aperture).printable
    record = json.loads((out / "design.json").read_text())
    # Levin's mask is centrosymmetric; a range crossing focus must not end so
    assert record["tells_front_from_back"]
    assert len(record["losses"]) == 8 and all(np.isfinite(r["l1_m"]) for r in record["losses"])
    import trimesh

    mesh = trimesh.load(out / "mask.stl")
    assert mesh.is_watertight and mesh.volume > 0
    layers, volume, _, _ = printed(sliced(out / "mask.stl", tmp_path))  # what a printer is sent
    assert layers == 3 and volume == pytest.approx(mesh.volume, rel=0.12)


@pytest.mark.slow
def test_a_design_is_reproduced_by_its_seed(cli, tmp_path):
    # a mask must come back from its command: the seed fixes the start, the layouts and the
    # network (on one machine and installation: another CPU or library build rounds
    # differently, and over hundreds of steps a last-bit difference can flip a cell)
    runs = {}
    for name, seed in (("a", "0"), ("b", "0"), ("c", "1")):
        result = cli("design", "aperture", "--out", tmp_path / name, "--tiny", "--init", "random", "--seed", seed,
                     "--no-bench")
        assert result.code == 0, result.err
        runs[name] = ((tmp_path / name / "mask.svg").read_bytes(),
                      [r["l1_m"] for r in json.loads((tmp_path / name / "design.json").read_text())["losses"]])
    assert runs["a"] == runs["b"]
    assert runs["a"][1] != runs["c"][1] and runs["a"][0] != runs["c"][0]


def test_several_starts_keep_the_one_whose_network_reads_held_out_layouts_best(cli, tmp_path):
    result = cli("design", "aperture", "--out", tmp_path / "two", "--tiny", "--seed", "3", "--starts", "2", "--no-bench")
    assert result.code == 0, result.err
    record = json.loads((tmp_path / "two" / "design.json").read_text())
    scores = {r["seed"]: r["held_out_l1_m"] for r in record["starts"]}
    assert sorted(scores) == [3, 4] and all(np.isfinite(v) and v > 0 for v in scores.values())
    assert scores[3] != scores[4]
    best = min(scores, key=scores.get)
    assert record["seed"] == best and record["held_out_l1_m"] == scores[best]
    assert (tmp_path / "two" / "mask.svg").read_bytes() == (tmp_path / "two" / "starts" / f"seed-{best}.svg").read_bytes()
    for r in record["starts"]:
        assert load_aperture(tmp_path / "two" / "starts" / f"seed-{r['seed']}.svg").raster(13).round().tolist() == r["grid"]
    # each start is its own run, untouched by the ones before it and scored on the same
    # held-out draw: the second start alone gives the same mask and the same score
    alone = cli("design", "aperture", "--out", tmp_path / "one", "--tiny", "--seed", "4", "--no-bench")
    assert alone.code == 0, alone.err
    single = json.loads((tmp_path / "one" / "design.json").read_text())
    assert single["grid"] == record["starts"][1]["grid"] and single["held_out_l1_m"] == scores[4]
    assert not (tmp_path / "one" / "starts").exists()


def test_a_rerun_leaves_only_its_own_starts_as_candidates(cli, tmp_path):
    out = tmp_path / "d"

    def design(*extra):
        return cli("design", "aperture", "--out", out, "--tiny", "--steps", "0", "--no-bench", *extra)

    assert design("--seed", "3", "--starts", "3").code == 0
    assert design("--seed", "5", "--starts", "2").code == 0
    assert sorted(p.name for p in (out / "starts").glob("*.svg")) == ["seed-5.svg", "seed-6.svg"]
    assert design("--seed", "5").code == 0
    assert not (out / "starts").exists()
    # a folder of the user's own by that name is refused before any work, and kept
    (out / "starts").mkdir()
    (out / "starts" / "notes.txt").write_text("mine")
    for starts in ("2", "1"):  # replaced by several starts, removed by one: neither touches it
        assert_one_line_error(design("--seed", "5", "--starts", starts), "starts", "not written by optisim")
    assert (out / "starts" / "notes.txt").read_text() == "mine"


def test_no_steps_write_the_printable_start_a_design_is_measured_against(cli, tmp_path):
    result = cli("design", "aperture", "--out", tmp_path / "start", "--tiny", "--seed", "3", "--steps", "0",
                 "--no-bench")
    assert result.code == 0, result.err
    record = json.loads((tmp_path / "start" / "design.json").read_text())
    assert not any(r["stage"] == "design" for r in record["losses"])
    # the start's cells (random, half open) made printable, and nothing else
    s = optimise.DesignSettings()
    start = mask_grid.initial_grid("random", s.grid, s.nozzle_mm, 3)
    logits = mask_grid.to_logits(start, s.start_logit, np.random.default_rng(3))
    allowed = mask_grid.allowed_cells(s.grid, s.nozzle_mm)
    expected = mask_grid.project_printable(start, allowed, logits, s.min_open_fraction, mask_grid.disc_cells(s.grid))
    assert record["grid"] == expected.astype(int).tolist()
    assert load_aperture(tmp_path / "start" / "mask.svg").raster(13).round().tolist() == record["grid"]
    assert np.isfinite(record["held_out_l1_m"]) and record["held_out_l1_m"] > 0


def test_the_progress_counts_every_unit_of_work_the_optimiser_does():
    """The bar reaches its end when the design does: the warm-up, the joint steps, the
    network's polish on the printed grid and the held-out windows of every start."""
    from optisim.cli import build_parser
    from optisim.cli.design import settings_from

    settings = settings_from(build_parser().parse_args(["design", "aperture", "--out", "x", "--tiny", "--starts", "2"]))
    recipe = optimise.wall_recipe(settings)
    sharp, depths = optimise.sharp_walls(recipe)
    rows = []
    optimise.optimise_starts(settings, sharp, depths, recipe, rows.append)
    assert len(rows) == optimise.work_units(settings)
    one = [r["stage"] for r in rows[:len(rows) // 2]]
    assert one == (["warmup"] * settings.warmup_steps + ["design"] * settings.steps
                   + ["polish"] * settings.polish_steps + ["score"] * settings.held_out_windows)
    assert [r["stage"] for r in rows[len(rows) // 2:]] == one


@pytest.fixture(scope="module")
def tiny_walls():
    """The ``--tiny`` settings, their wall recipe and its rendered sharp walls and depths."""
    from optisim.cli import build_parser
    from optisim.cli.design import settings_from

    tiny = settings_from(build_parser().parse_args(["design", "aperture", "--out", "x", "--tiny"]))
    recipe = optimise.wall_recipe(tiny)
    return (tiny, recipe, *optimise.sharp_walls(recipe))


def test_each_step_records_the_cells_it_flipped_and_whether_the_mask_was_binary(tiny_walls):
    import dataclasses

    tiny, recipe, sharp, depths = tiny_walls

    def rows(lr: float) -> list[dict]:
        settings = dataclasses.replace(tiny, steps=12, lr_mask=lr, polish_steps=0, held_out_windows=1)
        return optimise.optimise_mask(settings, sharp, depths, recipe).losses

    moving, still = rows(1.0), rows(1e-6)
    for run in (moving, still):
        assert [r["flips"] for r in run if r["stage"] == "warmup"] == [0] * tiny.warmup_steps
        # the last quarter of the joint steps reads the binary mask
        assert [r["hard"] for r in run if r["stage"] == "design"] == [False] * 9 + [True] * 3
    assert sum(r["flips"] for r in moving) > 0  # steps of a whole logit flip cells
    assert all(r["flips"] == 0 for r in still)  # steps of 1e-6 flip none


def test_the_depth_bound_in_the_loss_steers_the_mask_to_tell_depths_apart(tiny_walls):
    import dataclasses

    tiny, recipe, sharp, depths = tiny_walls

    def bounds(weight: float) -> list[float]:
        settings = dataclasses.replace(tiny, steps=24, bound_weight=weight, polish_steps=0, held_out_windows=1)
        rows = optimise.optimise_mask(settings, sharp, depths, recipe).losses
        return [r["bound_m"] for r in rows if r["stage"] == "design"]

    steered, free = bounds(100.0), bounds(0.0)
    assert steered[0] == pytest.approx(free[0])  # the same start, the same first step
    # the binarisation alone raises the bound from the grey start (beta 1 to 12): 2.1 to
    # 3.2 mm on the tiny walls without the weight, to 2.3 with it
    assert steered[-1] < 0.8 * free[-1]


def test_the_polish_before_the_score_lowers_the_networks_rate_to_zero(tiny_walls):
    # at the full rate the last steps' noise decided the held-out score of a mask
    import dataclasses

    tiny, recipe, sharp, depths = tiny_walls
    settings = dataclasses.replace(tiny, polish_steps=5)
    rows = []
    optimise.optimise_mask(settings, sharp, depths, recipe, rows.append)
    rates = [r["lr_network"] for r in rows if r["stage"] == "polish"]
    assert rates == pytest.approx([settings.lr_network * (1 - i / 5) for i in range(5)])


def test_the_mask_learning_rate_and_the_wall_depths_reach_the_settings():
    from optisim.cli import build_parser
    from optisim.cli.design import settings_from

    def settings(*extra):
        return settings_from(build_parser().parse_args(["design", "aperture", "--out", "x", *extra]))

    default, gpu = optimise.DesignSettings(), optimise.DesignSettings.gpu()
    assert (settings().lr_mask, settings().depth_count) == (default.lr_mask, default.depth_count)
    assert settings("--gpu").depth_count == gpu.depth_count
    chosen = settings("--mask-lr", "0.3", "--wall-depths", "12", "--min-open", "0.25", "--bound-weight", "5")
    assert (chosen.lr_mask, chosen.depth_count, chosen.min_open_fraction, chosen.bound_weight) == (0.3, 12, 0.25, 5)
    assert settings().bound_weight == default.bound_weight == 0
    assert settings().min_open_fraction == default.min_open_fraction
    assert settings("--gpu", "--wall-depths", "8").depth_count == 8
    assert optimise.wall_recipe(chosen).bank.depth_count == 12  # the walls rendered


def test_the_printed_mask_keeps_the_throughput_asked_for(cli, tmp_path):
    # a random start opens about half the 89 cells inside the rim: a third of the disc
    result = cli("design", "aperture", "--out", tmp_path / "d", "--tiny", "--steps", "0", "--min-open", "0.45",
                 "--no-bench")
    assert result.code == 0, result.err
    record = json.loads((tmp_path / "d" / "design.json").read_text())
    assert record["settings"]["min_open_fraction"] == 0.45
    assert 0.45 <= record["starts"][0]["open_fraction"] < 0.5
    assert load_aperture(tmp_path / "d" / "mask.svg").open_fraction >= 0.45


def test_a_design_starts_from_an_earlier_designs_mask_file(cli, tmp_path):
    # --steps 0 writes the printable start: a printable mask comes back cell for cell
    earlier = Path(__file__).resolve().parents[2] / "apertures" / "designed" / "far12.svg"
    shares = load_aperture(earlier).raster(13 * 8).reshape(13, 8, 13, 8).mean(axis=(1, 3))
    cells = shares.round()
    assert np.allclose(shares, cells, atol=1e-6)  # far12 lies on the 13 x 13 grid
    result = cli("design", "aperture", "--out", tmp_path / "d", "--tiny", "--steps", "0", "--init", earlier,
                 "--no-bench")
    assert result.code == 0, result.err
    record = json.loads((tmp_path / "d" / "design.json").read_text())
    assert record["settings"]["init"] == str(earlier)
    assert np.array_equal(record["start_grid"], cells) and np.array_equal(record["grid"], cells)
    random = cli("design", "aperture", "--out", tmp_path / "r", "--tiny", "--steps", "0", "--no-bench")
    assert not np.array_equal(json.loads((tmp_path / "r" / "design.json").read_text())["grid"], cells)


def test_the_thread_count_reaches_the_optimisation(cli, tmp_path, monkeypatch):
    # two designs side by side at every core each oversubscribe the cores (20x slower)
    import torch

    import optisim.cli._checks as checks

    cores = checks.usable_cores()
    refused = cli("design", "aperture", "--out", tmp_path / "d", "--threads", str(cores + 1), "--no-bench")
    assert_one_line_error(refused, "--threads", f"more than this machine's {cores} cores")
    assert not (tmp_path / "d").exists()
    calls = []
    monkeypatch.setattr(torch, "set_num_threads", calls.append)
    monkeypatch.setattr(checks, "usable_cores", lambda: 4)
    result = cli("design", "aperture", "--out", tmp_path / "d", "--tiny", "--steps", "0", "--threads", "3", "--no-bench")
    assert result.code == 0, result.err
    assert calls == [3]


def test_a_design_stopped_before_its_files_leaves_no_folder(cli, tmp_path, monkeypatch):
    # the optimisation is most of a design's time: a Ctrl-C there must not leave a marked,
    # empty folder that reads as a result (or as a cache to resume)
    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(optimise, "optimise_starts", stopped)
    result = cli("design", "aperture", "--out", tmp_path / "d", "--tiny", "--no-bench")
    assert result.code == 130 and "partial output removed" in result.err
    assert list(tmp_path.iterdir()) == []


def test_a_design_stopped_while_it_writes_leaves_the_earlier_design_whole(cli, tmp_path, monkeypatch):
    # a mask beside another run's STL or record would be printed as what it is not
    out = tmp_path / "d"
    first = cli("design", "aperture", "--out", out, "--tiny", "--steps", "0", "--seed", "3", "--starts", "2",
                "--no-bench")
    assert first.code == 0, first.err
    before = {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert {"mask.svg", "mask.stl", "design.json", "starts/seed-4.svg"} <= set(before)

    def stopped(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(optimise, "evolution_strip", stopped)  # after the SVG, the STL and the loss curve
    again = cli("design", "aperture", "--out", out, "--tiny", "--steps", "0", "--seed", "5", "--no-bench")
    assert again.code == 130
    assert {str(p.relative_to(out)): p.read_bytes() for p in out.rglob("*") if p.is_file()} == before


def test_a_design_runs_where_asked_and_refuses_a_missing_cuda(cli, tmp_path, monkeypatch):
    result = cli("design", "aperture", "--out", tmp_path / "d", "--tiny", "--steps", "0", "--device", "cpu",
                 "--no-bench")
    assert result.code == 0, result.err
    assert "steps on cpu" in result.out
    assert json.loads((tmp_path / "d" / "design.json").read_text())["device"] == "cpu"
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    refused = cli("design", "aperture", "--out", tmp_path / "e", "--tiny", "--device", "cuda", "--no-bench")
    assert_one_line_error(refused, "--device cuda", "no CUDA device")
    assert not (tmp_path / "e").exists()


def test_bad_design_input_is_one_line(cli, tmp_path):
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--depths", "near"), "--depths")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--depths", "2:1"), "--depths")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--grid", "40"), "--grid", "nozzle")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--steps", "99999"), "--steps")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--steps", "-1"), "--steps", "between 0")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--starts", "0"), "--starts")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--init", "banana"), "banana",
                          "unknown aperture")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--init", tmp_path / "no.svg"),
                          "no.svg", "no such file")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--init", "w", "--starts", "2"),
                          "--starts 2", "--init random")
    for value in ("0", "2"):
        assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--mask-lr", value), "--mask-lr")
    for value in ("-1", "101"):
        assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--bound-weight", value),
                              "--bound-weight", "between 0 and 100")
    for value in ("0", "0.9"):  # 13 x 13 cells inside the rim cover 67 % of the disc
        assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--min-open", value), "--min-open",
                              "between 0 and 0.67")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--threads", "0"), "--threads",
                          "at least 1")
    for value in ("1", "99"):
        assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--wall-depths", value),
                              "--wall-depths", "between 2")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--starts", "2", "--init", "w"),
                          "--starts", "--init random")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--starts", "16", "--steps", "2000"),
                          "--starts", "32000")
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "d", "--scene-samples", "64"),
                          "--scene-samples", "no further scene")  # --bench quick has none
    assert not (tmp_path / "d").exists()


def test_the_design_benchmark_takes_the_scene_samples_of_bench_apertures():
    from optisim.cli import build_parser
    from optisim.cli.design import benchmark_settings
    from optisim.factory.recipe import load_recipe

    args = build_parser().parse_args(["design", "aperture", "--out", "d", "--bench", "medium", "--scene-samples", "96"])
    scenes = benchmark_settings(args).scenes
    assert [s.recipe for s in scenes] == ["clutter_eval", "edges_eval"]
    for scene in scenes:
        own = load_recipe(scene.recipe)
        grown = load_recipe(scene.recipe, list(scene.sets))
        assert own.samples != 96 and grown.samples == 96
        assert grown.seed == own.seed and grown.scenes == own.scenes  # the same scenes, more of them


def test_the_verdict_needs_ten_percent_and_separate_intervals():
    from optisim.cli.design import verdict

    def row(name, l1, low, high):  # as summary_rows writes them, the mean depth's L1 beside
        return {"aperture": name, "l1_cm": l1, "l1_interval_cm": f"[{low}, {high}]", "baseline_l1_cm": 50.0}

    six = [row("w", 12.0, 11.5, 13.0), row("zhou1", 13.0, 12.0, 14.0), row("pinhole", 30.0, 25.0, 35.0)]
    assert verdict([row("mask", 10.0, 9.0, 11.0), *six]).endswith(": reached")
    assert "against w" in verdict([row("mask", 10.0, 9.0, 11.0), *six])
    assert verdict([row("mask", 10.0, 9.0, 11.6), *six]).endswith("not reached")  # intervals overlap
    assert verdict([row("mask", 11.5, 10.0, 11.2), *six]).endswith("not reached")  # only 4 % lower

    def on_clutter(r, l1, low, high):
        return {**r, "clutter_eval_l1_cm": l1, "clutter_eval_l1_interval_cm": f"[{low}, {high}]"}

    # better on the box is not enough: the target holds on every scene of the benchmark
    clutter_six = [on_clutter(r, 15.0, 14.0, 16.0) for r in six]
    lines = verdict([on_clutter(row("mask", 10.0, 9.0, 11.0), 14.8, 13.0, 16.5), *clutter_six],
                    ["clutter_eval"]).splitlines()
    assert lines[0].endswith(": reached") and "on clutter_eval" in lines[1] and lines[1].endswith("not reached")
    assert lines[-1] == "target on 2 benchmark(s): not reached"
    both = verdict([on_clutter(row("mask", 10.0, 9.0, 11.0), 12.0, 11.0, 13.0), *clutter_six], ["clutter_eval"])
    assert both.splitlines()[-1] == "target on 2 benchmark(s): reached"
    # the paired difference with the best of the six, where the report has it
    from optisim.design.stats import Interval

    paired = {"box": {"w": Interval(-0.02, -0.031, -0.009)}}
    assert "paired -2.0 cm [-3.1, -0.9]" in verdict([row("mask", 10.0, 9.0, 11.0), *six], [], paired)


def test_paired_differences_are_the_designed_mask_minus_each_other():
    from optisim.design.report import paired_differences, separation

    def result(name, errors):
        return {"aperture": name, "focus_distance": 0.5, "learned": {"errors_m": errors, "scenes": {}}}

    mask, w = [[0.10, 0.12, 0.11], [0.11, 0.13, 0.12]], [[0.12, 0.15, 0.13], [0.13, 0.16, 0.14]]
    for order in ([result("w", w), result("mask", mask)], [result("mask", mask), result("w", w)]):
        d = paired_differences({"box": separation(order)}, "mask", 0.5)["box"]["w"]
        assert d.mean == pytest.approx(np.mean(mask) - np.mean(w)) and d.low < d.mean < d.high < 0


@pytest.mark.parametrize("sensor", ["small", "crop"])
def test_the_gpu_settings_window_and_its_margin_fit_the_frames(sensor):
    # on the crop the PSF is 4x wider in pixels: the small sensor's GPU window would not fit
    from optisim.factory.observe import camera_for

    settings = optimise.DesignSettings.gpu(sensor=sensor)
    recipe = optimise.wall_recipe(settings)
    camera = camera_for(recipe)
    size, margin = optimise.psf_window(camera, recipe.bank.depths, recipe.render.supersample)
    blur = max(optimise.optics_blur(camera, z) for z in (settings.depth_min, settings.depth_max))
    assert size >= recipe.render.supersample * blur and margin >= size / 2 / recipe.render.supersample
    assert settings.crop[0] + 2 * margin <= camera.sensor.height
    assert settings.crop[1] + 2 * margin <= camera.sensor.width
    optimise.check_recipe_window(settings, recipe)


def test_a_window_that_cannot_fit_its_margin_is_refused_before_any_render(cli, tmp_path, monkeypatch):
    # at the full pitch the GPU window with the margin of a range out to 10 m exceeds the
    # frames, which the optimiser used to find only after the walls were rendered
    rendered = []
    monkeypatch.setattr(optimise, "sharp_walls", lambda *a, **k: rendered.append(1))
    result = cli("design", "aperture", "--out", tmp_path / "d", "--gpu", "--sensor", "crop", "--depths", "0.5:10",
                 "--no-bench")
    assert_one_line_error(result, "112 x 256 px", "does not fit the 180 x 320 frames", "--depths")
    assert rendered == [] and not (tmp_path / "d").exists()
    settings = optimise.DesignSettings(sensor="crop")
    with pytest.raises(Exception, match="does not fit"):
        optimise.check_window(settings.crop, 43, 180, 320)
    optimise.check_window(settings.crop, 42, 180, 320)  # 96 + 2 x 42 = 180: just fits


def test_the_designed_mask_is_benchmarked_with_the_settings_asked_for():
    """--bench medium benchmarks beside the six with the settings that tell masks apart;
    --seeds changes only the seeds, and quick stays the default."""
    import dataclasses

    from optisim.cli import build_parser
    from optisim.cli.design import benchmark_settings
    from optisim.design.run import BenchSettings

    def parsed(*extra):
        return benchmark_settings(build_parser().parse_args(["design", "aperture", "--out", "x", *extra]))

    assert parsed() == BenchSettings.quick()
    assert parsed("--bench", "medium", "--seeds", "3") == dataclasses.replace(BenchSettings.medium(), seeds=3)
    assert parsed("--tiny", "--bench", "medium") == BenchSettings.tiny()
    assert parsed("--bench", "medium", "--sensor", "crop") == dataclasses.replace(BenchSettings.medium(),
                                                                                 learned_sensor="crop")


def test_the_design_images_its_walls_on_the_sensor_its_benchmark_reads():
    """--sensor crop renders the design's walls at the full sensor's own pitch on the same
    pixels, as the benchmark's crop does; small keeps the binned pitch."""
    from optisim.cli import build_parser
    from optisim.cli.design import settings_from
    from optisim.config import SENSOR_PRESETS
    from optisim.errors import OptisimError

    for sensor, preset in (("small", "small"), ("crop", "full")):
        settings = settings_from(build_parser().parse_args(["design", "aperture", "--out", "x", "--sensor", sensor]))
        camera = optimise.wall_recipe(settings).camera.sensor
        assert settings.sensor == sensor and (camera.width, camera.height) == (320, 180)
        assert camera.pixel_pitch == SENSOR_PRESETS[preset].pixel_pitch
    with pytest.raises(OptisimError, match="small, crop"):
        optimise.wall_recipe(optimise.DesignSettings(sensor="full"))


def test_a_design_for_a_calibrated_camera_blurs_its_walls_through_that_lens(cli, tmp_path):
    """--camera (as ``calibrate psf`` writes it) sets the lens the walls are blurred with and
    the pitch of the crop, for the design and the benchmark beside it alike: the blur of the
    design's camera is Eq. 1 for the file's focal length and mask scale."""
    from optisim.cli import build_parser
    from optisim.cli.design import benchmark_settings, settings_from
    from optisim.factory.observe import camera_for

    camera = tmp_path / "camera.toml"
    camera.write_text('preset = "full"\n[lens]\nfocal_length = 0.025\nmask_scale = 0.9\n'
                      '[sensor]\npixel_pitch = 6e-6\n')
    args = build_parser().parse_args(["design", "aperture", "--out", "x", "--sensor", "crop", "--camera", str(camera)])
    settings = settings_from(args)
    seen = camera_for(optimise.wall_recipe(settings))
    assert (seen.sensor.width, seen.sensor.height, seen.sensor.pixel_pitch) == (320, 180, 6e-6)
    # Eq. 1: the blur circle is the stop's diameter times f / (Z_f - f) times |Z - Z_f| / Z
    stop = 9e-3 * 0.9
    for z in (0.3, 1.0, 2.5):
        expected = stop * 0.025 / (0.5 - 0.025) * abs(z - 0.5) / z / 6e-6
        assert optimise.optics_blur(seen, z) == pytest.approx(expected, rel=1e-9)
    assert benchmark_settings(args).camera == settings.camera  # the benchmark beside it: the same lens
    default = camera_for(optimise.wall_recipe(settings_from(build_parser().parse_args(
        ["design", "aperture", "--out", "x", "--sensor", "crop"]))))
    assert (default.lens.focal_length, default.lens.mask_scale, default.sensor.pixel_pitch) == (0.016, 1.0, 4.86e-6)

    out = tmp_path / "d"
    result = cli("design", "aperture", "--out", out, "--tiny", "--steps", "0", "--no-bench", "--camera", camera)
    assert result.code == 0, result.err
    lens = json.loads((out / "design.json").read_text())["settings"]["camera"]["lens"]
    assert (lens["focal_length"], lens["mask_scale"]) == (0.025, 0.9)
    for bad, says in (("[lens]\nfocal_length = -1\n", "focal_length"), ("[lens\n", "invalid TOML")):
        camera.write_text(bad)
        assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "e", "--tiny", "--camera", camera), says)
    assert_one_line_error(cli("design", "aperture", "--out", tmp_path / "e", "--camera", tmp_path / "none.toml"),
                          "no such file")
    assert not (tmp_path / "e").exists()
