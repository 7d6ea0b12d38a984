"""Intervals, paired differences and the ranking that ranks only what is separated,
checked against simulated benchmarks whose true errors are known."""

from __future__ import annotations

import numpy as np
import pytest

from optisim.design import stats


def simulated(rng, means, seeds=2, samples=12, shared_sd=0.07, own_sd=0.1, sample_sd=0.3, noise_sd=0.05):
    """errors[seed, sample] per configuration: the true mean, times a training seed's effect
    (relative: a part every configuration shares, and a part of its own, as training reacts
    to the mask), times a sample's difficulty (shared: every configuration sees the same
    scenes), times noise."""
    shared = rng.normal(0, shared_sd, (seeds, 1))
    difficulty = 1 + rng.normal(0, sample_sd, (1, samples))
    return {name: mean * (1 + shared + rng.normal(0, own_sd, (seeds, 1))) * difficulty
            * (1 + rng.normal(0, noise_sd, (seeds, samples)))
            for name, mean in means.items()}


def test_intervals_cover_the_true_mean_with_two_seeds():
    rng = np.random.default_rng(1)
    means = {f"m{k}": 0.1 + 0.02 * k for k in range(6)}
    covered = total = 0
    for _ in range(300):
        errors = simulated(rng, means)
        pooled = stats.pooled_seed_variance(errors)
        for name, e in errors.items():
            iv = stats.interval(e, pooled)
            # the configuration's mean over all seeds and scenes (each factor has mean one)
            covered += iv.low <= means[name] <= iv.high
            total += 1
    assert 0.90 <= covered / total <= 0.99


def test_equal_masks_are_rarely_called_different_with_two_seeds():
    # the case that a bootstrap over two seeds got wrong: training noise independent per mask
    rng = np.random.default_rng(2)
    means = {f"m{k}": 0.1 for k in range(6)}
    separated = total = 0
    for _ in range(200):
        comparisons = stats.compare_all(simulated(rng, means))
        separated += sum(c.separated for c in comparisons)
        total += len(comparisons)
    assert separated / total <= 0.07


def test_a_much_better_mask_is_separated():
    rng = np.random.default_rng(3)
    means = {"good": 0.1, **{f"m{k}": 0.15 for k in range(5)}}  # 50 % worse
    found = total = 0
    for _ in range(100):
        comparisons = [c for c in stats.compare_all(simulated(rng, means)) if c.first == "good"]
        found += sum(c.separated and c.difference.mean < 0 for c in comparisons)
        total += len(comparisons)
    assert found / total >= 0.85


def test_pairing_separates_what_overlapping_intervals_cannot():
    rng = np.random.default_rng(4)
    scene = rng.uniform(0.05, 0.5, size=(3, 12))  # the error each scene causes, shared by both masks
    a = scene + rng.normal(0, 0.002, scene.shape)
    b = scene + 0.02 + rng.normal(0, 0.002, scene.shape)  # b is worse by 2 cm on every scene
    pooled = stats.pooled_seed_variance({"a": a, "b": b})
    ia, ib = stats.interval(a, pooled), stats.interval(b, pooled)
    assert ia.high > ib.low  # the unpaired intervals overlap ...
    d = stats.paired_difference(a, b, pooled)
    assert d.high < 0 and abs(d.mean + 0.02) < 0.003  # ... the paired difference does not contain zero


def test_ranks_tie_what_is_not_separated_and_the_sentence_says_so():
    rng = np.random.default_rng(5)
    scene = rng.uniform(0.05, 0.5, size=(3, 12))
    errors = {"good": scene + rng.normal(0, 0.003, scene.shape),
              "twin": scene + rng.normal(0, 0.003, scene.shape),
              "bad": scene + 0.05 + rng.normal(0, 0.003, scene.shape)}
    comparisons = stats.compare_all(errors)
    ranks = stats.ranks(errors, comparisons)
    assert ranks == {"good": 1, "twin": 1, "bad": 3}
    sentence = stats.separation_sentence(comparisons)
    assert "Cannot be separated" in sentence and "good vs twin" in sentence
    assert "good < bad" in sentence and "twin < bad" in sentence


def test_seed_effects_split_into_shared_and_own_relative_to_each_mean():
    # seed 1 is 10 % worse for both masks (shared), at two error levels
    low = np.array([[0.09, 0.09], [0.11, 0.11]])
    shared = stats.pooled_seed_variance({"low": low, "high": 3 * low})
    assert shared.shared == pytest.approx(0.02) and shared.own == pytest.approx(0.0)
    # seed 1 is 10 % worse for one mask and 10 % better for the other: their own
    own = stats.pooled_seed_variance({"a": low, "b": 3 * low[::-1]})
    assert own.shared == pytest.approx(0.0) and own.own == pytest.approx(0.04) and own.own_dof == 1
    # the shared part cancels in a paired difference, the own part does not
    a, b = low, low + 0.01
    d_shared = stats.paired_difference(a, b, shared)
    d_own = stats.paired_difference(a, b, own)
    assert d_shared.high - d_shared.low < 0.1 * (d_own.high - d_own.low)
    # both widen the interval of a configuration whose own seeds happen to agree
    agree = np.full((2, 2), 0.1)
    assert stats.interval(agree, shared).high > 0.11 and stats.interval(agree, own).high > 0.11


def test_one_seed_gives_sample_only_intervals_and_says_so():
    errors = {"a": np.array([[0.10, 0.12, 0.11]]), "b": np.array([[0.2, 0.25, 0.22]])}
    pooled = stats.pooled_seed_variance(errors)
    assert pooled.shared_dof == pooled.own_dof == 0
    iv = stats.interval(errors["a"], pooled)
    assert iv.low < 0.11 < iv.high and np.isfinite([iv.low, iv.high]).all()
    assert "One training seed" in stats.method_sentence(pooled, 2)


def test_a_benchmark_without_learned_errors_has_nothing_to_pool_or_separate():
    # `bench apertures --no-learned`: criteria only
    from optisim.design.report import separation

    assert stats.pooled_seed_variance({}) == stats.SeedVariance(0.0, 0, 0.0, 0)
    sep = separation([{"aperture": "w", "focus_distance": 0.5, "learned": None}])
    assert sep[0.5]["comparisons"] == [] and sep[0.5]["intervals"] == {}


def test_paired_errors_must_share_seeds_and_samples():
    with pytest.raises(ValueError, match="same seeds and samples"):
        stats.paired_difference(np.zeros((2, 5)), np.zeros((2, 4)), stats.SeedVariance(0.0, 1, 0.0, 1))


def test_a_sample_without_a_valid_pixel_is_left_out_of_every_configuration():
    # the same scenes for every mask: a sample with no valid depth pixel has no error in any
    import json

    from optisim.design.report import separation
    from optisim.design.run import errors_summary

    rng = np.random.default_rng(3)
    errors = simulated(rng, {"a": 0.10, "b": 0.20}, seeds=3, samples=8)
    holed = {name: e.copy() for name, e in errors.items()}
    for e in holed.values():
        e[:, 2] = np.nan
    summaries = {name: errors_summary(e, {"depth_range_m": 2.0, "baseline_l1_m": 0.5}) for name, e in holed.items()}
    text = json.dumps(summaries, allow_nan=False)  # strict JSON: the missing sample is null
    assert json.loads(text)["a"]["errors_m"][0][2] is None
    assert summaries["a"]["l1_m"] == pytest.approx(np.delete(errors["a"], 2, axis=1).mean())
    results = [{"aperture": name, "focus_distance": 0.5, "learned": s} for name, s in summaries.items()]
    sep = separation(results)[0.5]
    rest = {name: np.delete(e, 2, axis=1) for name, e in errors.items()}
    pooled = stats.pooled_seed_variance(rest)
    assert sep["intervals"]["a"] == stats.interval(rest["a"], pooled)
    assert sep["comparisons"][0].difference == stats.paired_difference(rest["a"], rest["b"], pooled)


def test_docstring_examples():
    import doctest

    result = doctest.testmod(stats, optionflags=doctest.ELLIPSIS)
    assert result.attempted >= 3 and result.failed == 0, f"{result.failed} of {result.attempted} examples failed"


def test_the_report_says_when_few_seeds_widen_every_single_interval():
    rng = np.random.default_rng(5)
    means = {"a": 0.1, "b": 0.12, "c": 0.15}
    two, five = (stats.pooled_seed_variance(simulated(rng, means, seeds=n)) for n in (2, 5))
    assert two.shared_dof == 1 and five.shared_dof == 4
    assert "shared part's t is 12.7" in stats.method_sentence(two, 3)
    assert "t is" not in stats.method_sentence(five, 3)


def swept(rng, means, seeds=3, distances=np.round(np.arange(0.5, 2.51, 0.1), 2), shared_sd=0.07, own_sd=0.08,
          noise_sd=0.25):
    """errors[seed, sample] on a sweep of distances (the box benchmark): each mask's error
    rises with distance (the benchmark itself, the same sweep every run), times a seed's
    effects, times each sample's own noise (render, events, how the net reads it)."""
    rise = 0.4 + distances**2
    rise = rise / rise.mean()  # mean one over the sweep: the true L1 is the mask's mean
    shared = rng.normal(0, shared_sd, (seeds, 1))
    return {name: mean * rise * (1 + shared + rng.normal(0, own_sd, (seeds, 1)))
            * (1 + rng.normal(0, noise_sd, (1, distances.size))) * (1 + rng.normal(0, 0.05, (seeds, distances.size)))
            for name, mean in means.items()}, distances


def test_a_sweep_of_distances_gets_intervals_that_cover_and_are_narrower_than_random_samples_would_give():
    # the rise with distance is the same in every rerun: it is not sampling noise
    rng = np.random.default_rng(7)
    means = {f"m{k}": 0.1 + 0.02 * k for k in range(6)}
    covered = total = 0
    widths = {"sweep": [], "random": []}
    for _ in range(300):
        errors, distances = swept(rng, means)
        pooled = stats.pooled_seed_variance(errors)
        for name, e in errors.items():
            iv = stats.interval(e, pooled, distances)
            covered += iv.low <= means[name] <= iv.high
            total += 1
            widths["sweep"].append(iv.high - iv.low)
            random = stats.interval(e, pooled)
            widths["random"].append(random.high - random.low)
    assert 0.90 <= covered / total <= 0.99
    assert np.mean(widths["sweep"]) < 0.85 * np.mean(widths["random"])
    # the order of the sweep, not the order of the table, is what counts
    errors, distances = swept(rng, means)
    order = rng.permutation(distances.size)
    pooled = stats.pooled_seed_variance(errors)
    assert stats.interval(errors["m0"], pooled, distances) == stats.interval(errors["m0"][:, order], pooled,
                                                                             distances[order])


def test_equal_masks_on_a_sweep_are_rarely_called_different():
    rng = np.random.default_rng(8)
    means = {f"m{k}": 0.1 for k in range(6)}
    separated = total = 0
    for _ in range(200):
        errors, distances = swept(rng, means)
        comparisons = stats.compare_all(errors, sweep=distances)
        separated += sum(c.separated for c in comparisons)
        total += len(comparisons)
    assert separated / total <= 0.07


def test_the_box_sweep_comes_from_the_recipe_and_random_scenes_have_none():
    from optisim.design.run import BenchSettings, sweep_distances, with_sweeps

    medium = BenchSettings.medium()
    name, box = sweep_distances(medium.eval_recipe, ("samples=21",))
    assert name == "box_obstacle_eval" and box == pytest.approx(np.round(np.arange(0.5, 2.51, 0.1), 2))
    assert sweep_distances(medium.eval_recipe, medium.eval_sets)[1] == box * 2  # the full set: every distance twice
    box = box * 2
    cached = {"aperture": "w", "focus_distance": 0.5,  # a result cached before sweeps were recorded
              "learned": {"errors_m": [[0.1] * 42], "scenes": {"clutter_eval": {"errors_m": [[0.2] * 32]}}}}
    learned = with_sweeps(cached, medium)["learned"]
    assert learned["sample_distances_m"] == box and learned["scenes"]["clutter_eval"]["sample_distances_m"] is None


def heteroscedastic(rng, means, own_sd, seeds=10, samples=32, shared_sd=0.05, sample_sd=0.3, noise_sd=0.05):
    """As :func:`simulated`, but training reacts to each mask by its own amount (``own_sd``
    per configuration): the open disc's seeds spread three times the W's on clutter."""
    shared = rng.normal(0, shared_sd, (seeds, 1))
    difficulty = 1 + rng.normal(0, sample_sd, (1, samples))
    return {name: mean * (1 + shared + rng.normal(0, own_sd[name], (seeds, 1))) * difficulty
            * (1 + rng.normal(0, noise_sd, (seeds, samples))) for name, mean in means.items()}


OWN_SD = {"steady": 0.04, "w": 0.05, "levin": 0.06, "zhou": 0.1, "open": 0.16}


def test_each_masks_own_seed_variance_is_estimated_without_bias():
    # spreads where an estimate is rarely below zero (it is clipped there, which raises its mean)
    own_sd = {"w": 0.05, "levin": 0.06, "zhou2": 0.08, "zhou": 0.1, "open": 0.16}
    rng = np.random.default_rng(11)
    means = {name: 0.15 for name in own_sd}
    estimates = {name: [] for name in own_sd}
    for _ in range(1000):  # seeds' effects alone: no scene noise adds to a seed's mean
        for name, sv in stats.seed_variances(heteroscedastic(rng, means, own_sd, samples=4, noise_sd=0.0)).items():
            estimates[name].append(sv.own)
            assert sv.own_dof == 9
    for name, sd in own_sd.items():
        # 1000 draws of a 9-dof variance: the mean within about 3 standard errors
        assert np.mean(estimates[name]) == pytest.approx(sd**2, rel=0.12), name


def test_a_steady_and_an_unsteady_mask_both_get_intervals_that_cover():
    rng = np.random.default_rng(12)
    means = {name: 0.1 + 0.02 * k for k, name in enumerate(OWN_SD)}
    covered = {"own": {n: 0 for n in OWN_SD}, "pooled": {n: 0 for n in OWN_SD}}
    width = {"own": [], "pooled": []}
    draws = 400
    for _ in range(draws):
        errors = heteroscedastic(rng, means, OWN_SD, sample_sd=0.15)  # the seeds' part matters most
        for how, variances in (("own", stats.seed_variances(errors)),
                               ("pooled", dict.fromkeys(errors, stats.pooled_seed_variance(errors)))):
            for name, e in errors.items():
                iv = stats.interval(e, variances[name])
                covered[how][name] += iv.low <= means[name] <= iv.high
                if name == "steady":
                    width[how].append(iv.high - iv.low)
    own = {n: c / draws for n, c in covered["own"].items()}
    assert all(0.89 <= c <= 0.995 for c in own.values()), own
    assert covered["pooled"]["open"] / draws < 0.88  # the pooled own part under-covers the unsteady mask ...
    assert np.mean(width["own"]) < 0.9 * np.mean(width["pooled"])  # ... and widens the steady one's


def test_equal_masks_of_unequal_steadiness_are_rarely_called_different():
    rng = np.random.default_rng(13)
    means = {name: 0.15 for name in OWN_SD}
    separated = total = 0
    for _ in range(300):
        comparisons = stats.compare_all(heteroscedastic(rng, means, OWN_SD))
        separated += sum(c.separated for c in comparisons)
        total += len(comparisons)
    assert separated / total <= 0.07


def test_few_seeds_or_two_masks_pool_the_own_part_and_the_report_says_how():
    rng = np.random.default_rng(14)
    means = {name: 0.15 for name in OWN_SD}
    few = heteroscedastic(rng, means, OWN_SD, seeds=stats.OWN_SEEDS - 1)
    assert set(stats.seed_variances(few).values()) == {stats.pooled_seed_variance(few)}
    two = {name: e for name, e in heteroscedastic(rng, means, OWN_SD).items() if name in ("w", "open")}
    assert set(stats.seed_variances(two).values()) == {stats.pooled_seed_variance(two)}
    many = stats.seed_variances(heteroscedastic(rng, means, OWN_SD, seeds=20))
    sentence = stats.method_sentence(many, len(many))
    assert "estimated from its own 20 seeds" in sentence and "(open)" in sentence
    assert "pooled over 5 configurations" in sentence
