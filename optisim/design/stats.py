"""Uncertainty of the learned error: intervals, paired differences and a ranking that ranks
only what the data separates.

A configuration's learned error is a table ``errors[seed, sample]``: the mean absolute
depth error of the network trained with one seed on one benchmark sample. Every
configuration of a benchmark is evaluated on the same scenes (the same recipe, seeds and
box distances, rendered through each mask), so two configurations are compared *paired*:
seed by seed and sample by sample.

The mean over seeds and samples varies with the samples and with the training seed
(weights and sample order). A seed's effect has two parts: one every mask shares (seed 1
trained better than seed 0 for every mask on the medium box) and one of its own (how
training reacts to this mask: two masks one cell apart, trained with the same seeds,
differed by 4.9 cm on one scene). A paired difference cancels the shared part and keeps
the other, which a mask's own two or three seeds cannot estimate: a bootstrap over two
seeds sees three seed sets, and it called those two masks significantly different.

So the seed effects are pooled over every configuration of the comparison, relative to
each configuration's mean (training noise grows with the error), and split as in a
two-way layout of configurations x seeds: the seeds' mean over configurations (the shared
part, ``seeds - 1`` degrees of freedom) and the residual (the mask's own part,
``(configurations - 1) x (seeds - 1)``). From :data:`OWN_SEEDS` seeds on, and with three
configurations or more, each configuration's own part is estimated from its own seeds
instead (:func:`seed_variances`): training reacts to some masks far more than to others
(on the medium clutter set, a seed moved the open disc's L1 by 19 % of its own and the W's
by 3 %), and a pooled own part then widens the steady masks' intervals and narrows the
unsteady ones' below their coverage. The samples' part comes from the seed-averaged
errors (for a pair, of their differences) per sample. The interval is Student's t with
Welch-Satterthwaite degrees of freedom on the sum of the parts (random effects; Searle,
Casella & McCulloch 1992). Where the samples are a systematic sweep (the box at every
distance of its list) rather than random scenes, the samples' part is the successive-
difference estimator of systematic sampling along the sweep (:func:`_sample_term`): the
error's rise with distance is what the benchmark measures, not sampling noise. It is
slightly conservative: the shared estimate includes a share of the own part, and the
seed x sample interaction is counted twice. A difference is significant at 95 % when its
interval excludes zero.
"""

from __future__ import annotations

import dataclasses
import itertools
import math

import numpy as np
from scipy import stats as sps


@dataclasses.dataclass(frozen=True)
class Interval:
    """A mean and its 95 % interval."""

    mean: float
    """Mean over seeds and samples."""
    low: float
    """Lower end of the 95 % interval."""
    high: float
    """Upper end."""

    def excludes_zero(self) -> bool:
        return self.low > 0 or self.high < 0


@dataclasses.dataclass(frozen=True)
class SeedVariance:
    """Variances of a seed's effect on a configuration's mean, relative to the mean squared:
    the part every configuration shares and the configuration's own, each with its degrees
    of freedom (zero where it cannot be estimated: one seed, or one configuration's own)."""

    shared: float
    shared_dof: int
    own: float
    own_dof: int


def per_seed(errors: np.ndarray) -> np.ndarray:
    """Mean over samples for each seed of ``errors[seed, sample]``."""
    return np.atleast_2d(np.asarray(errors, dtype=np.float64)).mean(axis=1)


def common_samples(errors: dict[str, np.ndarray]) -> np.ndarray:
    """Which samples have an error for every seed of every configuration (a boolean mask).

    A sample without a valid depth pixel has no error (NaN); the scenes are the same for
    every configuration, so it is left out of all of them and the rest still pair.

        >>> common_samples({"a": np.array([[1.0, np.nan, 3.0]]), "b": np.array([[2.0, 2.0, 2.0]])}).tolist()
        [True, False, True]
    """
    tables = [np.atleast_2d(np.asarray(e, dtype=np.float64)) for e in errors.values()]
    return np.logical_and.reduce([np.isfinite(e).all(axis=0) for e in tables]) if tables else np.ones(0, bool)


def pooled_seed_variance(errors: dict[str, np.ndarray] | list[np.ndarray]) -> SeedVariance:
    """The seed effects of all configurations (same seeds), split into shared and own.

    Example: seed 1 is 10 % worse than seed 0 for both, so nothing is their own:
        >>> sv = pooled_seed_variance([np.array([[0.9], [1.1]]), np.array([[1.8], [2.2]])])
        >>> round(sv.shared, 6), sv.shared_dof, round(sv.own, 6), sv.own_dof
        (0.02, 1, 0.0, 1)
    """
    tables = list(errors.values() if isinstance(errors, dict) else errors)
    if not tables:  # nothing learned (criteria only)
        return SeedVariance(0.0, 0, 0.0, 0)
    means = np.stack([per_seed(e) for e in tables])  # (configurations, seeds)
    configurations, seeds = means.shape
    if seeds < 2:
        return SeedVariance(0.0, 0, 0.0, 0)
    relative = means / np.maximum(means.mean(axis=1, keepdims=True), 1e-12) - 1
    shared = relative.mean(axis=0)
    own = relative - shared
    own_dof = (configurations - 1) * (seeds - 1)
    return SeedVariance(float((shared**2).sum() / (seeds - 1)), seeds - 1,
                        float((own**2).sum() / own_dof) if own_dof else 0.0, own_dof)


#: From this many seeds on, a configuration's own seed effect is estimated from its own seeds
#: (their variance then has 7 degrees of freedom or more, t = 2.36 at 7), not pooled.
OWN_SEEDS = 8


def seed_variances(errors: dict[str, np.ndarray]) -> dict[str, SeedVariance]:
    """Each configuration's seed variance: the shared part pooled over all of them, the own
    part pooled too (:func:`pooled_seed_variance`) or, from :data:`OWN_SEEDS` seeds on with
    three configurations or more, estimated from each one's own seeds.

    A configuration's residuals ``own[i, s]`` (its relative seed effects less their mean over
    the configurations) have expectation ``(seeds - 1) (v_i (1 - 2/C) + sum_j v_j / C^2)``
    for own variances ``v_j``: summed, they give ``sum_j v_j``, and each ``v_i`` follows
    (Grubbs's estimator of heteroscedastic variances in a two-way layout), with ``seeds - 1``
    degrees of freedom. With two configurations the residuals of the one are those of the
    other, negated: nothing tells them apart.
    """
    pooled = pooled_seed_variance(errors)
    names = list(errors)
    means = np.stack([per_seed(errors[n]) for n in names]) if names else np.zeros((0, 0))
    configurations, seeds = means.shape
    if seeds < OWN_SEEDS or configurations < 3:
        return {name: pooled for name in names}
    relative = means / np.maximum(means.mean(axis=1, keepdims=True), 1e-12) - 1
    own = relative - relative.mean(axis=0)
    q = (own**2).sum(axis=1) / (seeds - 1)
    total = q.sum() * configurations / (configurations - 1)
    each = np.maximum((q - total / configurations**2) / (1 - 2 / configurations), 0.0)
    return {name: dataclasses.replace(pooled, own=float(v), own_dof=seeds - 1) for name, v in zip(names, each)}


def _t_interval(mean: float, terms: list[tuple[float, int]]) -> Interval:
    """mean +- t * sqrt(sum of the variance terms), Welch-Satterthwaite degrees of freedom."""
    terms = [(v, d) for v, d in terms if v > 0]  # a term is non-zero only where its dof are
    total = sum(v for v, _ in terms)
    if total <= 0:
        return Interval(mean, mean, mean)
    dof = total**2 / sum(v**2 / d for v, d in terms)
    half = float(sps.t.ppf(0.975, dof)) * math.sqrt(total)
    return Interval(mean, mean - half, mean + half)


def _sample_term(table: np.ndarray, sweep: np.ndarray | None = None) -> tuple[float, int]:
    """Variance of the mean from the samples, of the seed-averaged errors per sample.

    Samples drawn at random (clutter, edges): their variance / N. Samples of a systematic
    sweep (the box at each of its distances, ``sweep`` the samples' distances): the
    error's change along the sweep is the benchmark, not noise, so the variance is the
    successive-difference estimator of systematic sampling, sum (e[i+1] - e[i])^2 /
    (2 (N - 1)) / N in the order of the sweep (Wolter 2007, ch. 8), with 2 (N-1)^2 / (3N - 4)
    degrees of freedom (its efficiency on random samples, 2/3). It is the within-distance
    noise plus the sweep's local slope, so still conservative where the error changes fast.
    """
    by_sample = table.mean(axis=0)
    n = by_sample.size
    if n < 2:
        return 0.0, 0
    if sweep is None:
        return float(by_sample.var(ddof=1)) / n, n - 1
    steps = np.diff(by_sample[np.argsort(np.asarray(sweep, dtype=np.float64), kind="stable")])
    return float((steps**2).sum() / (2 * (n - 1))) / n, max(1, round(2 * (n - 1) ** 2 / (3 * n - 4)))


def interval(errors: np.ndarray, seed_variance: SeedVariance, sweep: np.ndarray | None = None) -> Interval:
    """The mean of ``errors[seed, sample]`` with its 95 % interval (``sweep``: the samples'
    distances where they are a systematic sweep, see :func:`_sample_term`).

    Example:
        >>> iv = interval(np.full((3, 5), 0.1), SeedVariance(0.0, 2, 0.0, 4))
        >>> round(iv.mean, 6), round(iv.low, 6), round(iv.high, 6)
        (0.1, 0.1, 0.1)
    """
    e = np.atleast_2d(np.asarray(errors, dtype=np.float64))
    mean, seeds, sv = float(e.mean()), e.shape[0], seed_variance
    return _t_interval(mean, [(sv.shared * mean**2 / seeds, sv.shared_dof),
                              (sv.own * mean**2 / seeds, sv.own_dof), _sample_term(e, sweep)])


def paired_difference(a: np.ndarray, b: np.ndarray, seed_variance: SeedVariance,
                      sweep: np.ndarray | None = None, seed_variance_b: SeedVariance | None = None) -> Interval:
    """Mean of ``a - b`` (same seeds, same samples) and its 95 % paired interval: the shared
    seed effect cancels but for the two means' difference; both own effects remain, from
    one pooled estimate or, given ``seed_variance_b`` (``b``'s), from each one's own."""
    a, b = (np.atleast_2d(np.asarray(x, dtype=np.float64)) for x in (a, b))
    if a.shape != b.shape:
        raise ValueError(f"paired errors need the same seeds and samples, got {a.shape} and {b.shape}")
    ma, mb, seeds, sv = float(a.mean()), float(b.mean()), a.shape[0], seed_variance
    if seed_variance_b is None:  # one estimate of both: its degrees of freedom once
        own = [(sv.own * (ma**2 + mb**2) / seeds, sv.own_dof)]
    else:  # two independent estimates: Welch-Satterthwaite combines them
        own = [(sv.own * ma**2 / seeds, sv.own_dof), (seed_variance_b.own * mb**2 / seeds, seed_variance_b.own_dof)]
    return _t_interval(ma - mb, [(sv.shared * (ma - mb) ** 2 / seeds, sv.shared_dof), *own,
                                 _sample_term(a - b, sweep)])


@dataclasses.dataclass(frozen=True)
class Comparison:
    """Two configurations compared pairwise: ``difference`` is L1(first) - L1(second)."""

    first: str
    second: str
    difference: Interval

    @property
    def separated(self) -> bool:
        return self.difference.excludes_zero()


def compare_all(errors: dict[str, np.ndarray], seed_variance: SeedVariance | dict[str, SeedVariance] | None = None,
                sweep: np.ndarray | None = None) -> list[Comparison]:
    """Every pair of configurations, in the order given: ``seed_variance`` one for all, one
    per configuration, or (None) :func:`seed_variances`; ``sweep`` as in :func:`interval`."""
    sv = seed_variances(errors) if seed_variance is None else seed_variance
    sv = dict.fromkeys(errors, sv) if isinstance(sv, SeedVariance) else sv
    own_each = len(set(sv.values())) > 1  # each configuration's own estimate, not one pooled
    return [Comparison(a, b, paired_difference(errors[a], errors[b], sv[a], sweep, sv[b] if own_each else None))
            for a, b in itertools.combinations(errors, 2)]


def ranks(errors: dict[str, np.ndarray], comparisons: list[Comparison]) -> dict[str, int]:
    """Rank = 1 + the number of configurations significantly better: ties share a rank,
    so a rank is only as fine as the data can tell."""
    better = {name: 0 for name in errors}
    for c in comparisons:
        if c.separated:
            worse = c.first if c.difference.mean > 0 else c.second
            better[worse] += 1
    return {name: 1 + n for name, n in better.items()}


#: Below this many degrees of freedom of the seeds' shared part, the report says why single
#: intervals are wide (t = 12.7 at 1, 4.3 at 2, 3.2 at 3).
FEW_DOF = 3


def method_sentence(seed_variance: SeedVariance | dict[str, SeedVariance], configurations: int,
                    sweep: bool = False) -> str:
    """How the intervals were made, in words (and what they leave out): ``seed_variance``
    one for all or :func:`seed_variances`' per configuration; ``sweep``: the samples are a
    systematic sweep of distances."""
    each = seed_variance if isinstance(seed_variance, dict) else {"": seed_variance}
    sv = next(iter(each.values()), SeedVariance(0.0, 0, 0.0, 0))  # the shared part is every one's
    samples = (" The samples are a sweep of distances, so their part is the successive-difference estimator "
               "along it (systematic sampling), not their spread." if sweep else "")
    if sv.shared_dof == 0:
        return ("One training seed: the intervals hold the samples' variance only, not the training's; "
                "run more seeds (--seeds) for intervals that do." + samples)
    if len(set(each.values())) > 1:
        low, high = (min(each, key=lambda n: each[n].own), max(each, key=lambda n: each[n].own))
        text = (f"Intervals: Student's t over seeds and samples: a seed moves every mask's L1 by "
                f"{100 * math.sqrt(sv.shared):.0f} % (pooled over {configurations} configurations, "
                f"{sv.shared_dof} degree(s) of freedom) and each mask's own, estimated from its own "
                f"{sv.own_dof + 1} seeds, by {100 * math.sqrt(each[low].own):.0f} % ({low}) to "
                f"{100 * math.sqrt(each[high].own):.0f} % ({high}).")
    else:
        text = (f"Intervals: Student's t over seeds and samples, the seeds' effects pooled over {configurations} "
                f"configuration(s): a seed moves every mask's L1 by {100 * math.sqrt(sv.shared):.0f} % "
                f"({sv.shared_dof} degree(s) of freedom) and each mask's own by {100 * math.sqrt(sv.own):.0f} % "
                f"({sv.own_dof}).")
    if sv.shared_dof < FEW_DOF and sv.shared > 0:
        text += (f" With {sv.shared_dof + 1} seeds the shared part's t is {sps.t.ppf(0.975, sv.shared_dof):.1f}, "
                 "so a single interval is wide; the paired differences, where that part cancels, are the test "
                 "to read, and more seeds (--seeds) narrow both.")
    return text + samples


def separation_sentence(comparisons: list[Comparison], unit_scale: float = 100.0, unit: str = "cm") -> str:
    """In words: which pairs the benchmark separates at 95 % and which it cannot."""
    if not comparisons:
        return "Only one configuration: nothing to separate."
    separated, tied = [], []
    for c in comparisons:
        d = c.difference
        if c.separated:
            lo, hi = (c.first, c.second) if d.mean < 0 else (c.second, c.first)
            separated.append(f"{lo} < {hi} by {unit_scale * abs(d.mean):.1f} {unit} "
                             f"[{unit_scale * min(abs(d.low), abs(d.high)):.1f}, "
                             f"{unit_scale * max(abs(d.low), abs(d.high)):.1f}]")
        else:
            tied.append(f"{c.first} vs {c.second} ({unit_scale * d.mean:+.1f} {unit}, "
                        f"[{unit_scale * d.low:+.1f}, {unit_scale * d.high:+.1f}])")
    parts = []
    if separated:
        parts.append("Separated at 95 % (paired over seeds and samples): " + "; ".join(separated) + ".")
    if tied:
        parts.append("Cannot be separated (the interval of the difference contains zero, so they share a rank): "
                     + "; ".join(tied) + ".")
    return " ".join(parts)
