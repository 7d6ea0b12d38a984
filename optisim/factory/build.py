"""Sharded, resumable, deterministic dataset builds; verification; a picture of samples.

A dataset directory::

    manifest.json       recipe, its hash, package version, and per shard its sample
                        count and sha256 ("complete": true once every shard is in)
    shard-00000.h5 ...  the samples (format: optisim.factory.shard)

Shard i holds samples [i S, (i + 1) S) and is a pure function of (recipe, i): each
sample draws from its own seed, rendering is single-threaded per process, files carry
no timestamps; so its bytes are the same whatever the executor or the number of
workers. A shard is written under a hidden temporary name and renamed when complete,
and the manifest is rewritten (atomically) after every shard: a build killed at any
moment leaves only valid shards, and ``--resume`` picks up the rest.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from .. import __version__
from ..config import to_dict
from ..errors import OptisimError
from ..io import atomic_path, check_output_dir, held, read_json, sha256_file, temporary_name, write_json
from .recipe import Recipe, recipe_hash
from .shard import ShardData, write_shard

FORMAT = "optisim-dataset/1"


def shard_name(index: int) -> str:
    return f"shard-{index:05d}.h5"


def shard_samples(recipe: Recipe, index: int) -> range:
    return range(index * recipe.shard_size, min((index + 1) * recipe.shard_size, recipe.samples))


def make_shard(recipe: Recipe, index: int, bank_file: str | None = None) -> ShardData:
    """The samples of shard ``index`` (composed ones need the bank file)."""
    samples = shard_samples(recipe, index)
    if recipe.kind == "composed":
        from .bank import load_bank
        from .compose import compose_sample

        bank = load_bank(bank_file) if bank_file else None
        if bank is None:
            raise OptisimError(f"shard {index}: the event-frame bank {bank_file} is missing or unreadable")

        def sample(i: int) -> tuple:
            frame, depth, seed = compose_sample(bank, recipe, i)
            return frame, depth, depth > 0, np.nan, seed
    else:
        from .rendered import render_sample

        def sample(i: int) -> tuple:
            frame, depth, valid, distance, seed = render_sample(recipe, i)
            return frame, depth, valid, distance, seed

    data = None
    for k, i in enumerate(samples):
        frame, depth, valid, distance, seed = sample(i)
        if data is None:  # arrays of the whole shard, filled in place (no stacked copies)
            n = len(samples)
            data = ShardData(event_frame=np.empty((n, *frame.shape), np.float32),
                             depth=np.empty((n, *depth.shape), np.float32), valid=np.empty((n, *depth.shape), np.uint8),
                             index=np.asarray(list(samples), np.int64), seed=np.empty(n, np.int64),
                             object_distance=np.empty(n, np.float32))
        data.event_frame[k], data.depth[k], data.valid[k] = frame, depth, valid
        data.seed[k], data.object_distance[k] = seed, distance
    return data


def shard_attrs(recipe: Recipe, index: int, rhash: str) -> dict:
    from ..apertures import load_aperture
    from .observe import camera_for

    aperture = load_aperture(recipe.aperture)
    return {"kind": recipe.kind, "shard_index": index, "recipe_hash": rhash, "aperture": aperture.name,
            "aperture_sha256": aperture.sha256, "focus_distance": recipe.camera.lens.focus_distance,
            "representation": recipe.representation, "camera": to_dict(camera_for(recipe))}


def build_shard(recipe: Recipe, index: int, out_dir: str, bank_file: str | None) -> dict:
    """Write shard ``index`` into ``out_dir`` (temporary name, then rename); its manifest entry."""
    rhash = recipe_hash(recipe)
    data = make_shard(recipe, index, bank_file)
    path = Path(out_dir) / shard_name(index)
    with atomic_path(path) as tmp:
        write_shard(tmp, data, shard_attrs(recipe, index, rhash))
    return {"file": path.name, "samples": len(data), "sha256": sha256_file(path)}


def manifest(recipe: Recipe, shards: dict[int, dict], bank: str | None) -> dict:
    from ..apertures import load_aperture
    from .observe import camera_for

    aperture = load_aperture(recipe.aperture)
    return {
        "format": FORMAT,
        "name": recipe.name,
        "kind": recipe.kind,
        "version": __version__,
        "recipe_hash": recipe_hash(recipe),
        "recipe": to_dict(recipe),
        "aperture": aperture.name,
        "aperture_sha256": aperture.sha256,
        "focus_distance": recipe.camera.lens.focus_distance,
        "camera": to_dict(camera_for(recipe)),
        "representation": recipe.representation,
        "channels": recipe.channels,
        "samples": recipe.samples,
        "shard_size": recipe.shard_size,
        "bank": bank,
        "complete": len(shards) == recipe.shard_count,
        "shards": [shards[i] for i in sorted(shards)],
    }


def same_recipe(previous: dict, recipe: Recipe) -> bool:
    """Whether a dataset's manifest was built from ``recipe``: the same hash, or the same
    recipe naming a mask file of the same bytes at another path (moved or renamed since)."""
    if previous.get("recipe_hash") == recipe_hash(recipe):
        return True
    from ..apertures import load_aperture

    ours = json.loads(json.dumps(to_dict(recipe)))  # as the manifest stores it (lists, not tuples)
    theirs = previous.get("recipe") or {}
    return ({**theirs, "aperture": None} == {**ours, "aperture": None} and previous.get("version") == __version__
            and previous.get("aperture_sha256") == load_aperture(recipe.aperture).sha256)


def _finished_shards(recipe: Recipe, out: Path, resume: bool) -> dict[int, dict]:
    """Shards already built and intact (for ``--resume``); refuse to mix recipes."""
    entries = [p for p in out.iterdir() if not p.name.startswith(".")] if out.is_dir() else []
    if not entries:
        return {}
    if not resume:
        raise OptisimError(f"{out}: is not empty; add --resume to continue a build there, or choose another directory")
    path = out / "manifest.json"
    if not path.is_file():
        raise OptisimError(f"{out}: has files but no manifest.json; it is not a dataset this recipe can resume")
    previous = read_json(path)
    if not same_recipe(previous, recipe):
        raise OptisimError(f"{out}: was built from another recipe (hash {str(previous.get('recipe_hash'))[:12]}); "
                           "use a new directory")
    done = {}
    for entry in previous.get("shards", []):
        shard = out / entry["file"]
        if shard.is_file() and sha256_file(shard) == entry["sha256"]:
            done[int(entry["file"][6:11])] = entry
    return done


#: The names ``io.atomic_path`` gives a shard while it is written, and the folder's
#: writability probe while it exists (pid, 8 hex digits, the host's tag).
_SHARD_TEMPORARY = temporary_name(r"(?:shard-\d{5}\.h5|probe)")


def _remove_stale_temporaries(out: Path) -> None:
    """Shards a killed build left half-written, and its probe if the kill came while it
    existed, by their exact temporary names only: a hidden file of the user's in the folder
    is never one of them."""
    for stale in out.iterdir():
        if _SHARD_TEMPORARY.fullmatch(stale.name) and stale.is_file():
            stale.unlink(missing_ok=True)


def build_dataset(recipe: Recipe, out_dir: str | Path, executor, *, resume: bool = False,
                  progress: bool = True, log: Callable[[str], None] = print) -> dict:
    """Build (or resume) the dataset of ``recipe`` in ``out_dir``; returns the manifest. A
    second build into the same folder while one runs is refused: each would take the
    other's shards being written for stale ones."""
    out = check_output_dir(out_dir)
    with held(out):
        return _build(recipe, out, executor, resume, progress, log)


def _build(recipe: Recipe, out: Path, executor, resume: bool, progress: bool, log: Callable[[str], None]) -> dict:
    from ..progress import progress as bar

    done = _finished_shards(recipe, out, resume)
    out.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(out)
    bank_file = None
    if recipe.kind == "composed":
        from .bank import bank_entries, build_bank

        with bar(total=len(bank_entries(recipe)), desc="event-frame bank", unit="frame", enabled=progress) as b:
            path, rendered = build_bank(recipe, executor.run, lambda i, r: b.update())
            if not rendered:
                b.set_postfix_str("cached")
        bank_file = str(path)
        log(f"event-frame bank: {'rendered' if rendered else 'cached'} at {path}")
    write_json(out / "manifest.json", manifest(recipe, done, bank_file and Path(bank_file).stem))
    todo = [i for i in range(recipe.shard_count) if i not in done]
    skipped = sum(len(shard_samples(recipe, i)) for i in done)

    with bar(total=recipe.samples, initial=skipped, desc=f"{recipe.name} samples", unit="sample",
             enabled=progress) as b:
        def finished(k: int, entry: dict) -> None:
            done[todo[k]] = entry
            write_json(out / "manifest.json", manifest(recipe, done, bank_file and Path(bank_file).stem))
            b.update(entry["samples"])

        executor.run(build_shard, [(recipe, i, str(out), bank_file) for i in todo], finished)
    final = manifest(recipe, done, bank_file and Path(bank_file).stem)
    write_json(out / "manifest.json", final)
    return final


def verify_dataset(path: str | Path) -> list[str]:
    """Recheck every shard against the manifest; the list of problems (empty if sound)."""
    path = Path(path)
    meta = read_json(path / "manifest.json")
    if meta.get("format") != FORMAT:
        raise OptisimError(f"{path}: manifest.json is not an optisim dataset manifest")
    problems = []
    if not meta.get("complete"):
        problems.append(f"incomplete: {len(meta['shards'])} of {-(-meta['samples'] // meta['shard_size'])} shards")
    for entry in meta["shards"]:
        shard = path / entry["file"]
        if not shard.is_file():
            problems.append(f"{entry['file']}: missing")
        elif sha256_file(shard) != entry["sha256"]:
            problems.append(f"{entry['file']}: checksum mismatch (corrupted or modified)")
    return problems


def show_dataset(path: str | Path, out: str | Path, count: int = 6) -> Path:
    """A PNG grid of the first ``count`` samples: event frame beside depth."""
    from .shard import read_shard

    path = Path(path)
    meta = read_json(path / "manifest.json")
    frames, depths = [], []
    for entry in meta["shards"]:
        data, _ = read_shard(path / entry["file"])
        frames.extend(data.event_frame[:, 0]), depths.extend(data.depth)
        if len(frames) >= count:
            break
    if not frames:
        raise OptisimError(f"{path}: has no samples to show")
    frames, depths = frames[:count], depths[:count]
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(frames), 2, figsize=(8, 2.3 * len(frames)), squeeze=False)
    vmax = max(float(np.percentile(np.concatenate([f.ravel() for f in frames]), 99.5)), 1.0)
    for row, (frame, depth) in enumerate(zip(frames, depths)):
        axes[row, 0].imshow(frame, cmap="gray", vmin=0, vmax=vmax)
        shown = np.where(depth > 0, depth, np.nan)
        im = axes[row, 1].imshow(shown, cmap="turbo", vmin=0.3, vmax=3.0)
        for ax in axes[row]:
            ax.set_xticks([]), ax.set_yticks([])
        fig.colorbar(im, ax=axes[row, 1], fraction=0.03, label="depth (m)")
    axes[0, 0].set_title("event frame (events per pixel)")
    axes[0, 1].set_title("ground-truth depth")
    fig.suptitle(f"{meta['name']}: {meta['aperture']}, Z_f = {meta['focus_distance']} m", fontsize=10)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)
    return out
