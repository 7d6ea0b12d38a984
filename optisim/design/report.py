"""The benchmark report: figures like the paper's, a ranking, CSV, Markdown and HTML.

Figures (PNG, also embedded in ``report.html`` so it is one self-contained file):

* ``psf_montage_<aperture>.png`` - the PSF across depth for each focus distance (Fig. 4);
* ``error_vs_distance.png`` - learned L1 error against box distance, one panel per
  aperture, one line per focus distance (Fig. 5);
* ``blur_sensitivity.png`` - measured |ds/dZ| of every aperture against Eq. 7 (Fig. 3);
* ``criteria.png`` - Levin's discriminability and Zhou & Nayar's Wiener error across depth.
"""

from __future__ import annotations

import base64
import csv
import html
import math
from pathlib import Path

import numpy as np

from ..io import atomic_path, write_json

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    _plt().close(fig)


def psf_montage(results: list[dict], out: Path, aperture: str, max_columns: int = 8) -> Path:
    plt = _plt()
    rows = [r for r in results if r["aperture"] == aperture]
    depths = np.asarray(rows[0]["criteria"]["depths_m"])
    columns = np.unique(np.linspace(0, len(depths) - 1, min(max_columns, len(depths))).round().astype(int))
    fig, axes = plt.subplots(len(rows), len(columns), figsize=(1.5 * len(columns), 1.6 * len(rows) + 0.5),
                             squeeze=False)
    for i, r in enumerate(rows):
        psfs = np.load(r["_psfs"])["psfs"]
        c = psfs.shape[-1] // 2
        half = max(8, int(np.ceil(0.6 * max(r["criteria"]["blur_size_px"]))) + 2)
        for j, k in enumerate(columns):
            ax = axes[i, j]
            patch = psfs[k, max(c - half, 0):c + half + 1, max(c - half, 0):c + half + 1]
            ax.imshow(np.sqrt(patch / max(patch.max(), 1e-30)), cmap="inferno", interpolation="nearest")
            ax.set_xticks([]), ax.set_yticks([])
            if i == 0:
                ax.set_title(f"{depths[k]:.2f} m", fontsize=8)
            if j == 0:
                ax.set_ylabel(f"Z_f {r['focus_distance']:g} m", fontsize=8)
    fig.suptitle(f"PSF of {aperture} across depth (sqrt scale)", fontsize=10)
    fig.tight_layout()
    path = out / f"psf_montage_{aperture}.png"
    _save(fig, path)
    return path


def error_vs_distance(results: list[dict], out: Path) -> Path | None:
    learned = [r for r in results if r.get("learned")]
    if not learned:
        return None
    plt = _plt()
    apertures = list(dict.fromkeys(r["aperture"] for r in learned))
    cols = min(3, len(apertures))
    rows = math.ceil(len(apertures) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.2 * rows), squeeze=False, sharey=True)
    for ax in axes.ravel()[len(apertures):]:
        ax.axis("off")
    for ax, (letter, name) in zip(axes.ravel(), zip("abcdefghijklmnop", apertures)):
        for r in (r for r in learned if r["aperture"] == name):
            table = r["learned"].get("by_object_distance") or []
            if table:
                x = [row["object_distance_m"] for row in table]
                y = [100 * row["l1_m"] for row in table]
                ax.plot(x, y, "o-", label=f"Z_f = {r['focus_distance']:g} m")
        ax.set_title(f"({letter}) {name}", fontsize=10)
        ax.set_xlabel("object distance Z (m)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("L1 depth error (cm)")
    fig.suptitle("Learned depth error on the rendered box benchmark", fontsize=11)
    fig.tight_layout()
    path = out / "error_vs_distance.png"
    _save(fig, path)
    return path


def error_by_depth(results: list[dict], out: Path) -> Path | None:
    """Per scene (the box, then each further one), the learned L1 (solid) and the mean
    signed error (dashed) against true depth for every configuration (means over seeds),
    over the share of the scene's pixels at each depth: where a scene's error lies, such as
    a far wall that holds most pixels, and whether it is the networks reading too near."""
    learned = [r for r in results if (r.get("learned") or {}).get("by_depth")]
    if not learned:
        return None
    plt = _plt()
    scenes = [None, *scene_names(learned)]
    several = len({r["focus_distance"] for r in learned}) > 1
    fig, axes = plt.subplots(1, len(scenes), figsize=(4.6 * len(scenes), 3.6), squeeze=False)
    for ax, (letter, scene) in zip(axes[0], zip("abcdefghijklmnop", scenes)):
        share = ax.twinx()
        shown = False
        for k, r in enumerate(learned):
            profile = scene_learned(r, scene).get("by_depth") or []
            if not profile:
                continue
            x = [(row["depth_lo_m"] + row["depth_hi_m"]) / 2 for row in profile]
            label = r["aperture"] + (f" (Z_f = {r['focus_distance']:g} m)" if several else "")
            ax.plot(x, [100 * row["l1_m"] for row in profile], "o-", ms=3, color=f"C{k % 10}", label=label)
            if all("bias_m" in row for row in profile):  # results cached before the bias was kept have none
                ax.plot(x, [100 * row["bias_m"] for row in profile], "--", lw=1, color=f"C{k % 10}")
            if not shown:  # the same scenes through every mask: one set of bars
                total = sum(row["pixels"] for row in profile)
                width = profile[0]["depth_hi_m"] - profile[0]["depth_lo_m"]
                share.bar(x, [100 * row["pixels"] / total for row in profile], width=0.9 * width, color="0.85",
                          zorder=0)
                shown = True
        ax.set_zorder(share.get_zorder() + 1)
        ax.patch.set_visible(False)
        share.set_ylabel("pixels (%)", color="0.5", fontsize=8)
        ax.set_title(f"({letter}) {scene or 'box'}", fontsize=10)
        ax.set_xlabel("true depth (m)")
        ax.axhline(0.0, color="0.6", lw=0.6)
        ax.set_ylabel("L1 (solid), bias (dashed), cm")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Learned depth error against true depth (means over seeds), over the share of pixels (grey)",
                 fontsize=11)
    fig.tight_layout()
    path = out / "error_by_depth.png"
    _save(fig, path)
    return path


def blur_sensitivity(results: list[dict], out: Path) -> Path:
    plt = _plt()
    focuses = sorted({r["focus_distance"] for r in results})
    fig, axes = plt.subplots(1, len(focuses), figsize=(4.6 * len(focuses), 3.6), squeeze=False)
    for ax, focus in zip(axes[0], focuses):
        rows = [r for r in results if r["focus_distance"] == focus]
        first = rows[0]["criteria"]
        z = np.asarray(first["depths_m"])
        beyond = z > focus
        ax.plot(z[beyond], np.asarray(first["eq7_px_per_m"])[beyond], "k--", label="Eq. 7 (9 mm frame)")
        for r in rows:
            c = r["criteria"]
            ax.plot(z[beyond], np.asarray(c["sensitivity_px_per_m"])[beyond], label=r["aperture"])
        ax.set_yscale("log")
        ax.set_xlabel("object distance Z (m)")
        ax.set_ylabel("|ds/dZ| (px/m, 4.86 um px)")
        ax.set_title(f"Z_f = {focus:g} m", fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.suptitle("Blur sensitivity: PSF size (equal-moment disc diameter) vs Eq. 7", fontsize=10)
    fig.tight_layout()
    path = out / "blur_sensitivity.png"
    _save(fig, path)
    return path


def criteria_figure(results: list[dict], out: Path) -> Path:
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.8))
    for r in results:
        c = r["criteria"]
        z = np.asarray(c["depths_m"])
        label = f"{r['aperture']} Z_f={r['focus_distance']:g}"
        a.plot(0.5 * (z[1:] + z[:-1]), c["discriminability"], label=label)
        b.plot(z, c["wiener_error"], label=label)
    a.set_yscale("log"), b.set_yscale("log")
    a.set_title("Depth discriminability (Levin et al. 2007), higher is better", fontsize=9)
    b.set_title("Wiener deblurring error (Zhou & Nayar 2009), lower is better", fontsize=9)
    for ax in (a, b):
        ax.set_xlabel("depth (m)")
        ax.grid(alpha=0.3, which="both")
    a.set_ylabel("symmetric KL between neighbouring depths (nats)")
    b.set_ylabel("expected error per frequency")
    b.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    path = out / "criteria.png"
    _save(fig, path)
    return path


def scene_learned(result: dict, scene: str | None) -> dict:
    """A configuration's learned error on the box (``scene`` None) or on a further scene."""
    learned = result.get("learned") or {}
    return learned if scene is None else (learned.get("scenes") or {}).get(scene, {})


def scene_names(results: list[dict]) -> list[str]:
    """The further scenes the configurations were evaluated on, in order."""
    return list(dict.fromkeys(name for r in results for name in (r.get("learned") or {}).get("scenes") or {}))


def sample_sweep(results: list[dict], scene: str | None = None) -> list[float] | None:
    """The samples' distances where the box benchmark (or ``scene``) is a systematic sweep
    (the same for every configuration of a benchmark), else None: random scenes."""
    sweeps = [scene_learned(r, scene).get("sample_distances_m") for r in results if scene_learned(r, scene)]
    if not sweeps or any(s is None for s in sweeps):
        return None
    if any(s != sweeps[0] for s in sweeps):
        raise ValueError("configurations evaluated on different sweeps of distances cannot pair")
    return sweeps[0]


def separation(results: list[dict], scene: str | None = None) -> dict[float, dict]:
    """Per focus distance, the intervals and paired comparisons of its configurations'
    learned errors on the box (or on ``scene``), the training variance as :func:`~.stats.seed_variances`:
    ``{"intervals": {aperture: Interval}, "ranks": {aperture: rank}, "comparisons": [...],
    "sentence": str}``."""
    from .stats import (common_samples, compare_all, interval, method_sentence, ranks, seed_variances,
                        separation_sentence)

    out = {}
    where = "" if scene is None else f" on {scene}"
    for focus in sorted({r["focus_distance"] for r in results}):
        errors = {r["aperture"]: np.asarray(scene_learned(r, scene)["errors_m"], dtype=np.float64) for r in results
                  if r["focus_distance"] == focus and scene_learned(r, scene).get("errors_m")}
        shapes = {e.shape for e in errors.values()}
        if len(shapes) > 1:  # configurations computed with other settings cannot pair
            raise ValueError(f"Z_f = {focus:g} m{where}: learned errors of different shapes {sorted(shapes)}")
        keep = common_samples(errors)
        errors = {name: np.atleast_2d(e)[:, keep] for name, e in errors.items()}
        sweep = sample_sweep([r for r in results if r["focus_distance"] == focus], scene)
        if sweep is not None and len(sweep) != keep.size:
            raise ValueError(f"Z_f = {focus:g} m{where}: {len(sweep)} sweep distances for {keep.size} samples")
        sweep = None if sweep is None else np.asarray(sweep, dtype=np.float64)[keep]
        seeds = next(iter(errors.values())).shape[0] if errors else 0
        variances = seed_variances(errors)
        comparisons = compare_all(errors, variances, sweep)
        out[focus] = {"intervals": {name: interval(e, variances[name], sweep) for name, e in errors.items()},
                      "ranks": ranks(errors, comparisons), "comparisons": comparisons,
                      "sentence": f"At Z_f = {focus:g} m{where} ({keep.size} samples x "
                                  f"{seeds} seeds): " + separation_sentence(comparisons)
                      + " " + method_sentence(variances, len(errors), sweep is not None)}
    return out


def paired_differences(separations: dict[str, dict[float, dict]], name: str, focus: float) -> dict[str, dict]:
    """``{"box" or scene: {other aperture: Interval of L1(name) - L1(other)}}`` at ``focus``,
    from the :func:`separation` of the box and of each scene (``separations``, by those names)."""
    from .stats import Interval

    out = {}
    for where, sep in separations.items():
        out[where] = {}
        for c in sep.get(focus, {}).get("comparisons", []):
            d = c.difference
            if c.first == name:
                out[where][c.second] = d
            elif c.second == name:
                out[where][c.first] = Interval(-d.mean, -d.high, -d.low)
    return out


def _ends(sep: dict[float, dict], result: dict) -> dict:
    """``l1_low_m`` and ``l1_high_m`` of the result's interval in a :func:`separation`."""
    iv = sep.get(result["focus_distance"], {}).get("intervals", {}).get(result["aperture"])
    return {} if iv is None else {"l1_low_m": iv.low, "l1_high_m": iv.high}


def _interval(sep: dict[float, dict], result: dict) -> str:
    ends = _ends(sep, result)
    return f"[{100 * ends['l1_low_m']:.1f}, {100 * ends['l1_high_m']:.1f}]" if ends else ""


def with_intervals(results: list[dict], separated: dict[float, dict],
                   by_scene: dict[str, dict[float, dict]]) -> list[dict]:
    """The results as written to ``results.json``: each learned L1 (box and scenes) with the
    ends of its 95 % interval, private keys dropped."""
    out = []
    for r in results:
        r = {k: v for k, v in r.items() if not k.startswith("_")}
        if r.get("learned"):
            learned = {**r["learned"], **_ends(separated, r)}
            if learned.get("scenes"):
                learned["scenes"] = {name: {**there, **_ends(by_scene.get(name, {}), r)}
                                     for name, there in learned["scenes"].items()}
            r["learned"] = learned
        out.append(r)
    return out


def summary_rows(results: list[dict], separated: dict[float, dict] | None = None,
                 by_scene: dict[str, dict[float, dict]] | None = None) -> list[dict]:
    """One row per configuration, ranked within its focus distance by the learned L1 where
    the paired test separates configurations (ties share a rank), then by discriminability;
    ``separated`` and ``by_scene`` are the box's and each further scene's :func:`separation`."""
    separated = separation(results) if separated is None else separated
    by_scene = {name: separation(results, name) for name in scene_names(results)} if by_scene is None else by_scene
    rows = []
    for r in results:
        learned = r.get("learned") or {}
        ranks = separated.get(r["focus_distance"], {}).get("ranks", {})
        interval = _interval(separated, r)
        scenes = {}
        for name, sep in by_scene.items():
            there = scene_learned(r, name)
            scenes[f"{name}_l1_cm"] = round(100 * there["l1_m"], 2) if "l1_m" in there else ""
            scenes[f"{name}_l1_interval_cm"] = _interval(sep, r)
            scenes[f"{name}_rank"] = sep.get(r["focus_distance"], {}).get("ranks", {}).get(r["aperture"], "")
        rows.append({
            "rank": ranks.get(r["aperture"], ""),
            "aperture": r["aperture"],
            "focus_m": r["focus_distance"],
            "l1_cm": round(100 * learned["l1_m"], 2) if "l1_m" in learned else "",
            "l1_interval_cm": interval,
            "seeds": learned.get("seeds", ""),
            "error_pct": round(learned["l1_pct_of_range"], 2) if "l1_pct_of_range" in learned else "",
            "baseline_l1_cm": round(100 * learned["baseline_l1_m"], 2) if "baseline_l1_m" in learned else "",
            "discriminability_mean": round(r["criteria"]["discriminability_mean"], 2),
            "wiener_error_mean": float(f"{r['criteria']['wiener_error_mean']:.4g}"),
            "mtf_near_zero_pct": round(100 * r["criteria"]["near_zero_fraction_mean"], 2),
            "open_area_mm2": round(r["open_area_mm2"], 2),
            "light_f_number": round(r["light_f_number"], 2),
            "front_back": "yes" if r.get("tells_front_from_back", True) else "no",
            "printable": r["printable"],
            **scenes,
        })

    def order(row: dict) -> tuple:
        l1 = row["l1_cm"] if row["l1_cm"] != "" else math.inf
        rank = row["rank"] if row["rank"] != "" else 0
        return (row["focus_m"], rank, l1, -row["discriminability_mean"])

    rows.sort(key=order)
    return rows


def best_rows(rows: list[dict]) -> list[dict]:
    """The configurations no other is significantly better than, at the focus distance of
    the lowest L1 (all of them when nothing was learned)."""
    learned = [r for r in rows if r["l1_cm"] != ""]
    if not learned:
        return [max(rows, key=lambda r: r["discriminability_mean"])]
    top = min(learned, key=lambda r: r["l1_cm"])
    return sorted((r for r in learned if r["focus_m"] == top["focus_m"] and r["rank"] == top["rank"]),
                  key=lambda r: r["l1_cm"])


COLUMNS = [("rank", "rank at Z_f"), ("aperture", "aperture"), ("focus_m", "Z_f (m)"), ("l1_cm", "L1 (cm)"),
           ("l1_interval_cm", "95 % interval (cm)"), ("seeds", "seeds"), ("error_pct", "error (% of range)"), ("baseline_l1_cm", "mean-depth L1 (cm)"),
           ("discriminability_mean", "KL discriminability"), ("wiener_error_mean", "Wiener error"),
           ("mtf_near_zero_pct", "MTF near zero (%)"), ("open_area_mm2", "open area (mm^2)"),
           ("light_f_number", "light f-number"), ("front_back", "tells front from back"),
           ("printable", "printable")]


def columns_for(results: list[dict]) -> list[tuple[str, str]]:
    """The table's columns: :data:`COLUMNS`, then L1, interval and rank on each further scene."""
    extra = [(f"{name}{key}", f"{name} {title}") for name in scene_names(results)
             for key, title in (("_l1_cm", "L1 (cm)"), ("_l1_interval_cm", "95 % interval (cm)"), ("_rank", "rank"))]
    return [*COLUMNS, *extra]


def _markdown_table(rows: list[dict], columns: list[tuple[str, str]]) -> str:
    head = "| " + " | ".join(title for _, title in columns) + " |"
    rule = "|" + "---|" * len(columns)
    body = ["| " + " | ".join(str(row[k]) for k, _ in columns) + " |" for row in rows]
    return "\n".join([head, rule, *body])


def _embed(path: Path) -> str:
    data = base64.b64encode(path.read_bytes()).decode()
    return f'<img src="data:image/png;base64,{data}" alt="{html.escape(path.stem)}">'


def best_sentence(rows: list[dict]) -> str:
    """The headline: the best configuration, or the ones the data cannot separate from it."""
    best = best_rows(rows)
    where = f"at Z_f = {best[0]['focus_m']} m"
    if len(best) == 1:
        return f"Best: {best[0]['aperture']} {where}."
    names = ", ".join(r["aperture"] for r in best)
    return (f"Best {where}, not separated from each other at 95 %: {names} "
            f"(lowest mean L1: {best[0]['aperture']}).")


def symmetry_notes(results: list[dict]) -> list[str]:
    """Masks that cannot tell front from back focus, where the benchmark's depths cross focus."""
    ambiguous: dict[str, list[float]] = {}
    for r in results:
        if not r.get("tells_front_from_back", True) and min(r["criteria"]["depths_m"]) < r["focus_distance"]:
            ambiguous.setdefault(r["aperture"], []).append(r["focus_distance"])
    return [f"{name} is centrosymmetric: its PSF in front of focus equals the PSF beyond focus of the same blur, "
            f"so depths on either side of Z_f = {', '.join(f'{f:g}' for f in focuses)} m are ambiguous for it."
            for name, focuses in ambiguous.items()]


def write_report(results: list[dict], out: Path, title: str = "Aperture benchmark", notes: list[str] = (),
                 extra_figures: list[Path] = ()) -> dict[str, Path]:
    """Write every figure, ``results.csv``, ``results.json``, ``report.md`` and ``report.html``."""
    out.mkdir(parents=True, exist_ok=True)
    figures: list[tuple[str, Path]] = []
    for name in dict.fromkeys(r["aperture"] for r in results):
        figures.append((f"PSF of {name} across depth", psf_montage(results, out, name)))
    if (p := error_vs_distance(results, out)) is not None:
        figures.append(("Learned depth error against distance", p))
    if (p := error_by_depth(results, out)) is not None:
        figures.append(("Learned depth error against true depth, per scene", p))
    figures.append(("Blur sensitivity", blur_sensitivity(results, out)))
    figures.append(("Analytic criteria", criteria_figure(results, out)))
    figures.extend((p.stem.replace("_", " "), p) for p in extra_figures)
    separated = separation(results)
    by_scene = {name: separation(results, name) for name in scene_names(results)}
    rows = summary_rows(results, separated, by_scene)
    columns = columns_for(results)
    with atomic_path(out / "results.csv") as tmp:
        with open(tmp, "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=[k for k, _ in columns])
            writer.writeheader()
            writer.writerows({k: row[k] for k, _ in columns} for row in rows)
    write_json(out / "results.json", with_intervals(results, separated, by_scene))
    best = best_rows(rows)[0]
    headline = best_sentence(rows)
    source = next(r["aperture_source"] for r in results if r["aperture"] == best["aperture"])
    export = f"optisim aperture export {source} --out {best['aperture']}.stl"
    statements = [v["sentence"] for v in separated.values() if v["comparisons"]]
    statements += [v["sentence"] for sep in by_scene.values() for v in sep.values() if v["comparisons"]]
    statements += symmetry_notes(results)
    lines = [f"# {title}", "", *notes, "", f"**{headline}** To print it: `{export}`", "", "## Ranking", "",
             _markdown_table(rows, columns), "", *[f"{t}\n" for t in statements]]
    for caption, path in figures:
        lines += [f"## {caption}", "", f"![{caption}]({path.name})", ""]
    with atomic_path(out / "report.md") as tmp:
        tmp.write_text("\n".join(lines))
    table = "".join(
        "<tr>" + "".join(f"<td>{html.escape(str(row[k]))}</td>" for k, _ in columns) + "</tr>" for row in rows)
    head = "".join(f"<th>{html.escape(t)}</th>" for _, t in columns)
    sections = "".join(f"<h2>{html.escape(c)}</h2>{_embed(p)}" for c, p in figures)
    notes_html = "".join(f"<p>{html.escape(n)}</p>" for n in notes)
    statements_html = "".join(f"<p>{html.escape(t)}</p>" for t in statements)
    page = f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<style>body{{font-family:sans-serif;max-width:1200px;margin:2em auto;color:#222}}
table{{border-collapse:collapse;font-size:13px}}td,th{{border:1px solid #bbb;padding:3px 8px;text-align:right}}
th{{background:#eee}}img{{max-width:100%;display:block;margin:0.5em 0}}code{{background:#f3f3f3;padding:1px 4px}}</style>
</head><body><h1>{html.escape(title)}</h1>{notes_html}
<p><b>{html.escape(headline)}</b> To print it:
<code>{html.escape(export)}</code></p>
<h2>Ranking</h2><table><tr>{head}</tr>{table}</table>{statements_html}{sections}
<script>addEventListener("load",()=>{{const i=[...document.images];
document.body.dataset.images=i.filter(x=>x.complete&&x.naturalWidth>0).length+"/"+i.length}})</script>
</body></html>
"""
    with atomic_path(out / "report.html") as tmp:
        tmp.write_text(page)
    return {"html": out / "report.html", "markdown": out / "report.md", "csv": out / "results.csv"}

