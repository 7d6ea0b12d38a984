"""Dataset builds: the same bytes on any executor, resumable after a kill, verified."""

from __future__ import annotations

import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from conftest import REPO, assert_one_line_error
from optisim.factory.build import build_dataset, verify_dataset
from optisim.factory.executors import LocalExecutor, RayExecutor, TaskFailed
from optisim.factory.recipe import load_recipe

TINY = ["samples=6", "shard_size=2", "bank.depth_count=3", "bank.sharp_spp=4"]


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    """A bank cache of this module's own (the bank itself is rendered here too)."""
    path = tmp_path_factory.mktemp("cache")
    old = os.environ.get("OPTISIM_CACHE")
    os.environ["OPTISIM_CACHE"] = str(path)
    yield path
    if old is None:
        del os.environ["OPTISIM_CACHE"]
    else:
        os.environ["OPTISIM_CACHE"] = old


def build(recipe, out, executor, **kw):
    with executor:
        return build_dataset(recipe, out, executor, progress=False, log=lambda s: None, **kw)


def shard_hashes(manifest):
    return {s["file"]: s["sha256"] for s in manifest["shards"]}


@pytest.fixture(scope="module")
def reference(cache, tmp_path_factory):
    """The tiny recipe built in this process, one worker: the bytes to match."""
    recipe = load_recipe("quick", TINY)
    out = tmp_path_factory.mktemp("one") / "ds"
    return recipe, out, build(recipe, out, LocalExecutor(1))


def test_manifest_lists_every_shard(reference):
    recipe, out, manifest = reference
    assert manifest["complete"] and manifest["samples"] == 6 and manifest["kind"] == "composed"
    assert [s["file"] for s in manifest["shards"]] == ["shard-00000.h5", "shard-00001.h5", "shard-00002.h5"]
    assert manifest["recipe"]["aperture"] == "w" and len(manifest["recipe_hash"]) == 64
    assert json.loads((out / "manifest.json").read_text()) == manifest
    assert verify_dataset(out) == []


@pytest.mark.slow
def test_two_workers_and_ray_write_the_same_bytes(reference, tmp_path, monkeypatch):
    recipe, _, manifest = reference
    # a fresh bank cache too, so the bank is rendered by the pool's workers
    monkeypatch.setenv("OPTISIM_CACHE", str(tmp_path / "cache2"))
    two = build(recipe, tmp_path / "two", LocalExecutor(2))
    assert shard_hashes(two) == shard_hashes(manifest)
    assert two["bank"] == manifest["bank"]
    pytest.importorskip("ray", reason="Ray is the optional extra .[ray]")
    import ray

    monkeypatch.setenv("OPTISIM_CACHE", str(tmp_path / "cache3"))
    executor = RayExecutor(workers=2)  # a local cluster: ray.init(num_cpus=2)
    try:
        on_ray = build(recipe, tmp_path / "ray", executor)
        cpus = ray.cluster_resources().get("CPU")
        # a lambda travels by value (this test module is not importable on the workers)
        pids = executor.run(lambda seconds: (time.sleep(seconds), os.getpid())[1], [(0.5,)] * 4)
    finally:
        ray.shutdown()
    assert shard_hashes(on_ray) == shard_hashes(manifest)
    assert on_ray["bank"] == manifest["bank"]
    # the tasks ran in the cluster's worker processes, two at a time, not in this one
    assert cpus == 2 and len(set(pids)) >= 2 and os.getpid() not in pids, (cpus, pids)


def test_a_second_build_renders_no_bank(reference, tmp_path, monkeypatch):
    recipe, _, manifest = reference
    calls = []
    import optisim.factory.bank as bank

    monkeypatch.setattr(bank, "render_entry", lambda *a: calls.append(a))
    again = build(load_recipe("quick", TINY + ["seed=5"]), tmp_path / "again", LocalExecutor(1))
    assert calls == [] and again["bank"] == manifest["bank"]  # another seed, the same optics


@pytest.mark.slow
def test_killed_build_resumes_to_the_same_manifest(reference, tmp_path):
    recipe, _, _ = reference
    sets = TINY + ["samples=40"]
    uninterrupted = build(load_recipe("quick", sets), tmp_path / "whole", LocalExecutor(1))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "optisim.cli", "dataset", "build", "quick", "--out", str(out)]
    for s in sets:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            env={**os.environ, "TQDM_DISABLE": "1"})
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "shard-00001.h5").exists():
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = json.loads((out / "manifest.json").read_text())
    assert not partial["complete"], "the build finished before it could be killed"
    # whatever the moment of the kill, no file a reader would take for a shard is partial
    for shard in out.glob("shard-*.h5"):
        entry = next((s for s in partial["shards"] if s["file"] == shard.name), None)
        assert entry is None or entry["sha256"] == uninterrupted_hash(uninterrupted, shard.name)
    resumed = build(load_recipe("quick", sets), out, LocalExecutor(1), resume=True)
    assert resumed == uninterrupted
    assert not list(out.glob(".*"))


def test_a_build_removes_its_own_stale_temporaries_and_nothing_else(reference, tmp_path):
    """A killed build leaves ``.shard-NNNNN.h5.tmp-PID-XXXXXXXX`` (and ``.probe.tmp-PID-XXXXXXXX``
    if the kill came while it probed the folder); the next build removes
    exactly such names, never a hidden file of the user's that merely looks alike."""
    recipe, _, manifest = reference
    out = tmp_path / "ds"
    out.mkdir()
    stale = out / ".shard-00001.h5.tmp-4242-0123abcd"
    stale.write_bytes(b"half a shard")
    probe = out / ".probe.tmp-4242-89abcdef"  # the writability probe, killed before its unlink
    probe.write_bytes(b"optisim")
    theirs = [out / ".notes", out / ".shard-00000.h5.tmp-mine", out / ".shard-draft.tmp-1-0123abcd",
              out / ".probe.tmp-mine"]
    for path in theirs:
        path.write_text("the user's")
    assert shard_hashes(build(recipe, out, LocalExecutor(1))) == shard_hashes(manifest)
    assert not stale.exists() and not probe.exists()
    assert all(path.read_text() == "the user's" for path in theirs)


@pytest.mark.slow
def test_ctrl_c_stops_a_pool_build_and_leaves_no_partial_file(reference, tmp_path):
    out = tmp_path / "interrupted"
    cmd = [sys.executable, "-m", "optisim.cli", "dataset", "build", "quick", "--out", str(out), "--workers", "2"]
    for s in TINY + ["samples=200"]:
        cmd += ["--set", s]
    proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "TQDM_DISABLE": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))  # as from a terminal
    deadline = time.time() + 120
    while time.time() < deadline and not (out / "shard-00001.h5").exists():
        time.sleep(0.01)
    proc.send_signal(signal.SIGINT)  # to the parent alone: it must pass the interrupt on to its workers
    assert proc.wait(timeout=60) == 130, proc.stderr.read()
    left = sorted(p.name for p in out.iterdir())
    time.sleep(2)
    assert sorted(p.name for p in out.iterdir()) == left  # no worker goes on writing
    assert not [name for name in left if name.startswith(".")], left  # no partial shard
    assert len([name for name in left if name.startswith("shard-")]) < 100, "the build finished first"


def uninterrupted_hash(manifest, name):
    return shard_hashes(manifest)[name]


def test_resume_refuses_another_recipe(reference, tmp_path):
    recipe, out, _ = reference
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    from optisim.errors import OptisimError

    with pytest.raises(OptisimError, match="another recipe"):
        build(load_recipe("quick", TINY + ["seed=9"]), copy, LocalExecutor(1), resume=True)
    with pytest.raises(OptisimError, match="--resume"):
        build(recipe, copy, LocalExecutor(1))


def test_a_mask_file_moved_since_resumes_its_dataset_and_other_bytes_do_not(tmp_path):
    from optisim.apertures import load_aperture
    from optisim.errors import OptisimError

    first = tmp_path / "a" / "mine.svg"
    first.parent.mkdir()
    first.write_bytes((REPO / "apertures" / "w.svg").read_bytes())
    out = tmp_path / "ds"
    built = build(load_recipe("quick", TINY + [f'aperture="{first}"']), out, LocalExecutor(1))
    moved = tmp_path / "b" / "renamed.svg"
    moved.parent.mkdir()
    first.rename(moved)
    written = {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.h5")}
    again = build(load_recipe("quick", TINY + [f'aperture="{moved}"']), out, LocalExecutor(1), resume=True)
    assert shard_hashes(again) == shard_hashes(built)  # the shards taken up, none rebuilt
    assert {p.name: p.stat().st_mtime_ns for p in out.glob("shard-*.h5")} == written
    assert again["recipe"]["aperture"] == str(moved)
    other = tmp_path / "c" / "other.svg"
    other.parent.mkdir()
    other.write_bytes((REPO / "apertures" / "zhou2.svg").read_bytes())
    assert load_aperture(str(other)).sha256 != load_aperture(str(moved)).sha256
    with pytest.raises(OptisimError, match="another recipe"):
        build(load_recipe("quick", TINY + [f'aperture="{other}"']), out, LocalExecutor(1), resume=True)


def test_resume_rebuilds_a_corrupted_shard(reference, tmp_path):
    recipe, out, manifest = reference
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shard = copy / "shard-00001.h5"
    data = bytearray(shard.read_bytes())
    data[len(data) // 2] ^= 0xFF
    shard.write_bytes(bytes(data))
    assert verify_dataset(copy) == ["shard-00001.h5: checksum mismatch (corrupted or modified)"]
    assert build(recipe, copy, LocalExecutor(1), resume=True) == manifest
    assert verify_dataset(copy) == []


def test_verify_cli_catches_a_corrupted_byte(reference, tmp_path, cli):
    _, out, _ = reference
    copy = tmp_path / "copy"
    shutil.copytree(out, copy)
    shard = copy / "shard-00002.h5"
    data = bytearray(shard.read_bytes())
    data[-100] ^= 0x01
    shard.write_bytes(bytes(data))
    result = cli("dataset", "verify", copy)
    assert result.code == 1 and "shard-00002.h5: checksum mismatch" in result.out
    assert cli("dataset", "verify", out).code == 0


def test_show_draws_samples(reference, tmp_path, cli):
    _, out, _ = reference
    result = cli("dataset", "show", out, "--out", tmp_path / "grid.png", "--count", "3")
    assert result.code == 0
    from PIL import Image

    image = Image.open(tmp_path / "grid.png")
    assert image.size[0] > 300 and image.size[1] > 300
    assert len(np.unique(np.asarray(image.convert("L")))) > 10  # not blank


@pytest.mark.parametrize("sets, fragment", [
    (["colour=1"], "colour"),
    (["samples=0"], "samples"),
    (["aperture=hexagon"], "hexagon"),
    (["camera.lens.focus_distance=0.001"], "focus_distance"),
    (["layout.depth_max=9"], "layout.depth_max"),
    (["bank.phases=two"], "bank.phases"),
    # a mirror image reverses the projector's parallax: refused across the baseline
    (["augment.flip_horizontal=0.5"], "augment.flip_horizontal"),
    (["rig.baseline=[0.0,0.05,0.0]", "augment.flip_vertical=0.5"], "augment.flip_vertical"),
    # one PSF per depth across the view holds only for the pupil mount
    (["render.mount.mode=physical"], "bank.renderer"),
    (["warmup=-0.01"], "warmup"),
])
def test_bad_recipes_fail_with_one_line_and_write_nothing(cli, tmp_path, sets, fragment):
    out = tmp_path / "ds"
    args = ["dataset", "build", "quick", "--out", out]
    for s in sets:
        args += ["--set", s]
    assert_one_line_error(cli(*args), fragment)
    assert not out.exists()


def test_missing_recipe_is_one_line(cli, tmp_path):
    assert_one_line_error(cli("dataset", "build", tmp_path / "nope.toml", "--out", tmp_path / "ds"), "nope.toml")


def crash(x):
    raise RuntimeError(f"boom {x}")


def test_failures_are_retried_then_reported():
    executor = LocalExecutor(1, retries=2)
    attempts = []

    def flaky(x):
        attempts.append(x)
        if len(attempts) < 3:
            raise RuntimeError("transient")
        return x * 2

    assert executor.run(flaky, [(21,)]) == [42]
    assert len(attempts) == 3
    with pytest.raises(TaskFailed, match="boom 1"):
        executor.run(crash, [(1,)])


@pytest.mark.slow
def test_pool_reports_a_crashing_task_after_the_others_finish():
    done = []
    with LocalExecutor(2, retries=1) as executor:
        with pytest.raises(TaskFailed, match="1 of 3 tasks failed"):
            executor.run(_maybe_crash, [(0,), (1,), (2,)], lambda i, r: done.append(r))
    assert sorted(done) == [0, 2]


def _sleep_and_tell(folder, seconds, deaf):
    """Sleep in a worker, deaf to Ctrl-C if ``deaf`` (as one inside a native call is), once
    its pid is in ``folder``."""
    if deaf:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    (pathlib.Path(folder) / str(os.getpid())).write_text("deaf" if deaf else "")
    time.sleep(seconds)


def _interrupted_close(tmp_path, deaf: list[bool], grace: float, started_ignoring_sigint: bool = False
                       ) -> tuple[float, list[int]]:
    """Ctrl-C once every worker runs ``_sleep_and_tell``: the seconds from it to the pool's
    close, and the workers' pids. ``started_ignoring_sigint``: the workers start as a
    background job's do, with SIGINT ignored."""
    interrupted = []

    def interrupt():
        while len(list(tmp_path.iterdir())) < len(deaf):
            time.sleep(0.05)
        interrupted.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGINT)

    # the workers inherit this handler when they start; then this process hears Ctrl-C,
    # whoever started the suite (a run in the background ignores it)
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN if started_ignoring_sigint else signal.default_int_handler)
    try:
        with pytest.raises(KeyboardInterrupt):
            with LocalExecutor(len(deaf), interrupt_grace_s=grace) as executor:
                pool = executor._get_pool()
                for future in [pool.submit(time.sleep, 0.5) for _ in deaf]:  # every worker starts now
                    future.result()
                signal.signal(signal.SIGINT, signal.default_int_handler)
                threading.Thread(target=interrupt, daemon=True).start()
                executor.run(_sleep_and_tell, [(str(tmp_path), 600, d) for d in deaf])
    finally:  # the suite's own handler back, however the pool ended
        signal.signal(signal.SIGINT, previous)
    return time.monotonic() - interrupted[0], [int(p.name) for p in tmp_path.iterdir()]


@pytest.mark.slow
@pytest.mark.timeout(180)  # a close that waits for the deaf task fails, not hangs
def test_an_interrupt_kills_a_worker_that_does_not_stop_within_the_grace(tmp_path, capfd):
    took, pids = _interrupted_close(tmp_path, [True, False], grace=2.0)
    assert took < 30, took  # not the 600 s the deaf task sleeps
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)  # killed or stopped, and reaped
    assert "workers still running 2 s after the interrupt: killed" in capfd.readouterr().err


@pytest.mark.slow
@pytest.mark.timeout(180)  # a close that waits for the deaf task fails, not hangs
@pytest.mark.parametrize("started_ignoring_sigint", [False, True])
def test_workers_that_stop_at_an_interrupt_do_not_wait_for_the_grace(tmp_path, capfd, started_ignoring_sigint):
    took, pids = _interrupted_close(tmp_path, [False, False], grace=120.0,
                                    started_ignoring_sigint=started_ignoring_sigint)
    assert took < 60, took
    for pid in pids:
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert "killed" not in capfd.readouterr().err


def test_a_worker_the_pool_reaped_first_is_not_taken_for_a_stuck_one():
    """The pool's own thread joins its workers while an interrupted close waits for them: a
    worker it reaped first answers ``is_alive`` with True (its exit status went to the other
    waiter), and was once killed and reported as stuck. Its sentinel tells that it exited."""
    import multiprocessing

    from optisim.factory.executors import _still_running

    process = multiprocessing.get_context("spawn").Process(target=time.sleep, args=(0,))
    process.start()
    os.waitpid(process.pid, 0)  # reaped by another waiter, as the pool's thread does
    assert process.is_alive()  # what the close asked before
    start = time.monotonic()
    assert _still_running([process], start + 30.0) == []
    assert time.monotonic() - start < 5.0  # told at once, not after the grace


def _blas_threads(_):
    from threadpoolctl import threadpool_info

    return sorted({pool["num_threads"] for pool in threadpool_info() if pool["user_api"] in ("blas", "openmp")})


@pytest.mark.parametrize("workers", [1, 2])
def test_tasks_run_with_one_blas_thread_in_every_executor(workers):
    """A threaded matrix product sums in an order set by its thread count, which moves a
    PSF's last bits and events across their threshold: every executor runs its tasks on
    one BLAS thread (Ray's workers do by OMP_NUM_THREADS), here or in a pool."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=2), LocalExecutor(workers) as executor:
        assert executor.run(_blas_threads, [(0,), (1,)]) == [[1], [1]]


def _maybe_crash(x):
    if x == 1:
        raise RuntimeError("worker crash")
    return x


@pytest.mark.slow
def test_peak_memory_does_not_grow_with_the_number_of_shards(reference, tmp_path):
    """The same per-shard work, 4 shards or 24: the build's peak resident memory agrees."""
    code = (
        "import resource, sys\n"
        "from optisim.factory.build import build_dataset\n"
        "from optisim.factory.executors import LocalExecutor\n"
        "from optisim.factory.recipe import load_recipe\n"
        "r = load_recipe('quick', sys.argv[2:])\n"
        "build_dataset(r, sys.argv[1], LocalExecutor(1), progress=False, log=lambda s: None)\n"
        "print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)\n"
    )
    peaks = {}
    for shards in (4, 24):
        out = subprocess.run([sys.executable, "-c", code, str(tmp_path / f"ds{shards}"), *TINY,
                              f"samples={2 * shards}"], capture_output=True, text=True, check=True, cwd=REPO,
                             env={**os.environ})
        peaks[shards] = int(out.stdout.split()[-1])  # kilobytes
    assert peaks[24] - peaks[4] < 30_000, peaks  # < 30 MB more for 6x the shards


def test_no_progress_builds_without_a_bar(cli, reference, tmp_path):
    out = tmp_path / "quiet"
    args = ["dataset", "build", "quick", "--out", out, "--no-progress"]
    for s in TINY:
        args += ["--set", s]
    shown = cli(*args)
    assert shown.code == 0 and (out / "manifest.json").is_file()
    assert "it/s" not in shown.err and "sample" not in shown.err, shown.err
