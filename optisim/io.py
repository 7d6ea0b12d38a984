"""File output that never leaves a half-written file, and the formats shared by stages.

Every writer goes through :func:`atomic_path` (one file), :func:`atomic_dir` (a folder
of outputs) or :func:`staged` (the files of one result in a folder that holds more):
the data is written under a hidden temporary name beside the target and renamed into
place only when complete, so a crash or a bad input leaves nothing a reader could
mistake for a result (a run killed outright leaves its temporary folder, which the next
run into the same place removes). A folder optisim writes carries :data:`MARKER`; only
such a folder is ever replaced, so a folder of the user's own is never deleted. Verbs
check their outputs before any work with :func:`check_output_folder` and
:func:`check_output_file`.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import uuid
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import OptisimError


#: The file optisim leaves in every folder it writes: ``--overwrite`` replaces only a folder
#: that carries it, so a folder of the user's own is never deleted.
MARKER = ".optisim-output"


def _temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}")


def _clear_stale_siblings(path: Path) -> None:
    """Remove the temporary folders beside ``path`` that an optisim command killed outright
    (SIGKILL, a power cut: no handler runs) left: named as :func:`_temporary_sibling` names
    them, carrying :data:`MARKER` written on this host, by a process that is gone. A live
    writer's, another host's (a shared disk) and anything without the marker stay."""
    pattern = re.compile(rf"\.{re.escape(path.name)}\.tmp-(\d+)-[0-9a-f]{{8}}")
    with contextlib.suppress(OSError):
        for entry in path.parent.iterdir():
            found = pattern.fullmatch(entry.name)
            if found and entry.is_dir() and not entry.is_symlink() and _written_here(entry) \
                    and not _running(int(found.group(1))):
                shutil.rmtree(entry, ignore_errors=True)


def _written_here(folder: Path) -> bool:
    try:
        return json.loads((folder / MARKER).read_text()).get("host") == socket.gethostname()
    except (OSError, ValueError, AttributeError):
        return False


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # another user's process: alive
        return True
    return True


def ensure_writable_dir(directory: Path) -> None:
    """Create ``directory`` (and parents) or fail with one line saying why.

    Writability is proven by creating and removing a file: permission bits lie on
    read-only mounts and pseudo-filesystems (``/proc``, ``/sys``).
    """
    try:
        directory.mkdir(parents=True, exist_ok=True)
    except FileExistsError:
        raise OptisimError(f"{directory}: exists and is not a directory") from None
    except OSError as err:
        raise OptisimError(f"{directory}: cannot create output directory ({err.strerror})") from None
    _probe(directory)


def _check_can_create(directory: Path) -> None:
    """Fail unless ``directory`` exists writable or could be made in its nearest existing
    ancestor; creates nothing, so a refused command leaves no empty folders behind."""
    ancestor = directory
    while not ancestor.exists() and ancestor != ancestor.parent:
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise OptisimError(f"{ancestor}: exists and is not a directory")
    _probe(ancestor)


def _probe(directory: Path) -> None:
    probe = _temporary_sibling(directory / "probe")
    try:
        with open(probe, "wb") as fh:
            fh.write(b"optisim")
    except OSError as err:
        raise OptisimError(f"{directory}: output directory is not writable ({err.strerror})") from None
    finally:
        with contextlib.suppress(OSError):
            probe.unlink()


def is_optisim_output(path: Path) -> bool:
    """True if ``path`` is a folder an optisim command wrote (it carries :data:`MARKER`)."""
    return (path / MARKER).is_file()


def _check_replaceable(path: Path, overwrite: bool) -> None:
    if not path.exists() and not path.is_symlink():
        return
    if path.is_symlink() or not path.is_dir():
        raise OptisimError(f"{path}: exists and is not a directory; choose another --out")
    if not any(path.iterdir()):
        return
    if not is_optisim_output(path):
        raise OptisimError(f"{path}: folder is not empty and was not written by optisim; choose another --out "
                           "(--overwrite replaces only a folder optisim wrote)")
    if not overwrite:
        raise OptisimError(f"{path}: holds an earlier optisim output; pass --overwrite to replace it")


def check_output_dir(path: str | Path) -> Path:
    """Fail early, before any work, if ``path`` cannot become an output directory.

    For folders a verb resumes into and checks by its own manifest (``dataset build``);
    every other verb uses :func:`check_output_folder`.
    """
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OptisimError(f"{path}: exists and is not a directory")
    _check_can_create(path.parent)
    return path


def check_resumable_folder(path: str | Path) -> Path:
    """Fail early unless ``path`` can be a folder a verb writes in place and resumes into
    (a cache of finished work): absent, empty, or carrying :data:`MARKER`. Give it the
    marker with :func:`mark_output_folder` before writing."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise OptisimError(f"{path}: exists and is not a directory; choose another --out")
    if path.is_dir() and any(path.iterdir()) and not is_optisim_output(path):
        raise OptisimError(f"{path}: folder is not empty and was not written by optisim; choose another --out")
    _check_can_create(path.parent)
    return path


def check_output_folder(path: str | Path, *, overwrite: bool = False) -> Path:
    """Fail early, before any work, unless ``path`` can become an output folder written whole
    by :func:`atomic_dir`: it does not exist, is empty, or (with ``overwrite``) carries :data:`MARKER`."""
    path = Path(path)
    _check_replaceable(path, overwrite)
    _check_can_create(path.parent)
    return path


def check_output_file(path: str | Path, *, overwrite: bool = False, suffix: str | None = None,
                      option: str = "--out") -> Path:
    """Fail early unless ``path`` can be written: a writable folder, and no file there
    unless ``overwrite``; ``suffix`` (e.g. ``".exr"``) is the required extension."""
    path = Path(path)
    if suffix is not None and path.suffix.lower() != suffix:
        raise OptisimError(f"{option} {path}: expected a {suffix} file name")
    if path.is_dir():
        raise OptisimError(f"{option} {path}: is a directory, expected a file path")
    if path.exists() and not overwrite:
        raise OptisimError(f"{option} {path}: file exists; pass --overwrite to replace it")
    _check_can_create(path.parent)
    return path


def mark_output_folder(path: str | Path) -> Path:
    """Create ``path`` and give it :data:`MARKER`: for a folder written in place (it resumes)."""
    path = Path(path)
    ensure_writable_dir(path)
    (path / MARKER).write_text(json.dumps({"format": "optisim-output/1", "optisim_version": __version__,
                                           "host": socket.gethostname()}) + "\n")
    return path


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; rename it onto ``path`` on success.

    Example:
        >>> import tempfile; d = Path(tempfile.mkdtemp())
        >>> with atomic_path(d / "x.txt") as tmp:
        ...     _ = tmp.write_text("hello")
        >>> (d / "x.txt").read_text()
        'hello'
    """
    with atomic_paths(path) as (tmp,):
        yield tmp


@contextlib.contextmanager
def atomic_paths(*paths: str | Path) -> Iterator[list[Path]]:
    """Yield temporary paths to write; rename them all onto ``paths`` on success, or
    none: files that belong together (an image and its depth) are never left mixed,
    new with old, nor an old one lost because its partner could not be written."""
    paths = [Path(p) for p in paths]
    with contextlib.ExitStack() as stack:
        tmps = [stack.enter_context(_unlinked(_temporary_sibling(p))) for p in paths]
        for p in paths:
            if p.is_dir():
                raise OptisimError(f"{p}: is a directory, expected a file path")
            ensure_writable_dir(p.parent)
        yield tmps
        if len(paths) == 1:  # one rename is atomic by itself
            os.replace(tmps[0], paths[0])
        else:
            _swap_together(list(zip(tmps, paths)))


@contextlib.contextmanager
def staged(folder: str | Path, names: Sequence[str]) -> Iterator[Path]:
    """Yield a hidden folder inside ``folder`` to write the entries ``names`` into (files, or
    folders given :data:`MARKER`); on success they replace their namesakes in ``folder`` all
    together, and a namesake left unwritten goes too if it is a folder that carries the
    marker (a file cannot say whose it is, so it stays). On any exception ``folder`` is left
    as it was.

    For the files of one result that must not be mixed with an earlier run's, in a folder
    that holds other work (a design's mask, its STL and its record beside its benchmark).
    """
    folder = Path(folder)
    ensure_writable_dir(folder)
    _clear_stale_siblings(folder / "staged")
    stage = _temporary_sibling(folder / "staged")
    stage.mkdir()
    try:
        mark_output_folder(stage)  # says, if this process is killed outright, whose it was
        yield stage
        moves: list[tuple[Path | None, Path]] = []
        for name in names:
            source, target = stage / name, folder / name
            ours = target.is_dir() and not target.is_symlink() and is_optisim_output(target)
            if source.exists():
                if target.is_dir() and not target.is_symlink() and not ours and any(target.iterdir()):
                    raise OptisimError(f"{target}: folder is not empty and was not written by optisim; move it away")
                moves.append((source, target))
            elif ours:
                moves.append((None, target))
        _swap_together(moves)
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _swap_together(moves: list[tuple[Path | None, Path]]) -> None:
    """Rename every source onto its target (a target without a source is removed), all or
    none: signals held, the old entries set aside first and put back if a rename fails."""
    with _signals_held():
        olds: dict[Path, Path] = {}
        placed: list[Path] = []
        try:
            for _, target in moves:
                if target.exists() or target.is_symlink():
                    olds[target] = _temporary_sibling(target)
                    os.replace(target, olds[target])
            for source, target in moves:
                if source is not None:
                    os.replace(source, target)
                    placed.append(target)
        except BaseException:
            for target in placed:
                _remove(target)
            for target, old in olds.items():
                os.replace(old, target)
            raise
        for old in olds.values():
            _remove(old)


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


@contextlib.contextmanager
def _unlinked(path: Path) -> Iterator[Path]:
    """``path``, removed on exit if it is still there."""
    try:
        yield path
    finally:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


@contextlib.contextmanager
def atomic_dir(path: str | Path, *, overwrite: bool = True) -> Iterator[Path]:
    """Yield a hidden temporary folder beside ``path``; it becomes ``path`` when complete.

    The folder gets :data:`MARKER`. An existing ``path`` is replaced only if it is empty or
    (with ``overwrite``) carries the marker; anything else is refused, before and again
    at the end. On any exception (Ctrl-C, SIGTERM through the CLI's handler) the
    temporary folder is removed and ``path`` is left as it was.
    """
    path = Path(path)
    _check_replaceable(path, overwrite)
    ensure_writable_dir(path.parent)
    _clear_stale_siblings(path)
    tmp = _temporary_sibling(path)
    tmp.mkdir()
    try:
        mark_output_folder(tmp)
        yield tmp
        _check_replaceable(path, overwrite)  # it may have appeared while we worked
        with _signals_held():  # the swap completes, or the old folder stays where it was
            if path.exists():
                old = _temporary_sibling(path)
                os.replace(path, old)
                try:
                    os.replace(tmp, path)
                except BaseException:
                    os.replace(old, path)
                    raise
                shutil.rmtree(old, ignore_errors=True)
            else:
                os.replace(tmp, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def _signals_held() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP (delivered on exit) while a few renames must all happen."""
    held = {signal.SIGINT, signal.SIGTERM, signal.SIGHUP}
    try:
        previous = signal.pthread_sigmask(signal.SIG_BLOCK, held)
    except (AttributeError, ValueError, OSError):  # no POSIX signal masks here
        previous = None
    try:
        yield
    finally:
        if previous is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, previous)


def write_json(path: str | Path, data: Any) -> None:
    """Write ``data`` as indented JSON, atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(data, indent=2, sort_keys=False) + "\n")


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise OptisimError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise OptisimError(f"{path}: not valid JSON ({err})") from None


def stable_hash(data: Any) -> str:
    """sha256 of the canonical JSON of ``data``: the cache key of anything derived."""
    text = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def sha256_file(path: str | Path, chunk: int = 1 << 20) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        while block := fh.read(chunk):
            digest.update(block)
    return digest.hexdigest()


# ---------------------------------------------------------------------------------
# OpenEXR


def write_exr(path: str | Path, image: np.ndarray, channel: str = "Y", header: Mapping[str, Any] | None = None) -> None:
    """Write a single-channel float32 image (H, W) as a ZIP-compressed scanline EXR.

    ``Y`` is the luminance channel name every EXR reader shows as a grey image.
    ``header`` adds string attributes (e.g. the depth in metres of a PSF).
    """
    import OpenEXR

    image = np.ascontiguousarray(image, dtype=np.float32)
    if image.ndim != 2:
        raise ValueError(f"write_exr expects an (H, W) array, got shape {image.shape}")
    hdr: dict[str, Any] = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    for key, value in (header or {}).items():
        hdr[key] = str(value)
    with atomic_path(path) as tmp:
        with OpenEXR.File(hdr, {channel: image}) as exr:
            exr.write(str(tmp))


def read_exr(path: str | Path, channel: str | None = None) -> np.ndarray:
    """Read one channel of an EXR as float32 (H, W); the only channel if not named."""
    import OpenEXR

    path = Path(path)
    if not path.is_file():
        raise OptisimError(f"{path}: no such file")
    try:
        with OpenEXR.File(str(path)) as exr:
            channels = exr.channels()
            if channel is None:
                if len(channels) != 1:
                    raise OptisimError(f"{path}: has channels {sorted(channels)}; name the one to read")
                channel = next(iter(channels))
            if channel not in channels:
                raise OptisimError(f"{path}: no channel {channel!r} (has {sorted(channels)})")
            return np.asarray(channels[channel].pixels, dtype=np.float32)
    except OptisimError:
        raise
    except Exception as err:  # OpenEXR raises bare RuntimeErrors for unreadable files
        raise OptisimError(f"{path}: not a readable OpenEXR file ({err})") from None
