"""File output that never leaves a half-written file, and the formats shared by stages.

Every writer goes through :func:`atomic_path` (one file), :func:`atomic_dir` (a folder
of outputs) or :func:`staged` (the files of one result in a folder that holds more):
the data is written under a hidden temporary name beside the target and renamed into
place only when complete, so a crash or a bad input leaves nothing a reader could
mistake for a result (a run killed outright leaves its temporary, which the next run into
the same place removes). Where an old result gives way, it is set aside and a
journal says so until the new one is in place: a run killed outright in those few renames
is completed or undone by the next command that writes there, and the old result is
never lost. Everything renamed into place is flushed to the disk first, and the journal
before the first rename (:func:`_durable`): after a power cut a target holds its old
entry or the whole new one, never a new name over data that never reached the disk. A
folder optisim writes carries :data:`MARKER`; only
such a folder is ever replaced, so a folder of the user's own is never deleted. Verbs
check their outputs before any work with :func:`check_output_folder` and
:func:`check_output_file`.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import re
import shutil
import signal
import socket
import stat
import uuid
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .errors import OptisimError


#: The file optisim leaves in every folder it writes: ``--overwrite`` replaces only a folder
#: that carries it, so a folder of the user's own is never deleted.
MARKER = ".optisim-output"


def _host_tag() -> str:
    """8 hex digits of this host's name: a temporary file carries no marker, so its name
    says which host's process wrote it."""
    return hashlib.sha256(socket.gethostname().encode()).hexdigest()[:8]


def _temporary_sibling(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}-{_host_tag()}")


def temporary_name(name: str, pid: str = r"\d+") -> re.Pattern:
    """What :func:`_temporary_sibling` names the temporaries of entries whose names match the
    regex ``name``, by the processes ``pid`` matches (captured), and the writer's host tag
    (captured; absent in the names of earlier versions)."""
    return re.compile(rf"\.{name}\.tmp-({pid})-[0-9a-f]{{8}}(?:-([0-9a-f]{{8}}))?")


def _clear_stale_siblings(path: Path) -> None:
    """Remove the temporaries beside ``path`` that an optisim command killed outright
    (SIGKILL, a power cut: no handler runs) left: named as :func:`_temporary_sibling` names
    them, by a process of this host that is gone; a folder must carry :data:`MARKER` written
    on this host, a file the host's tag in its name. A live writer's, another host's (a
    shared disk) and anything else stay."""
    pattern = temporary_name(re.escape(path.name))
    prefix = f".{path.name}.tmp-"
    with contextlib.suppress(OSError):
        for entry in os.scandir(path.parent):
            found = pattern.fullmatch(entry.name) if entry.name.startswith(prefix) else None
            if found is None or entry.is_symlink() or _running(int(found.group(1))):
                continue
            if entry.is_dir() and _written_here(Path(entry.path)):
                shutil.rmtree(entry.path, ignore_errors=True)
            elif entry.is_file() and found.group(2) == _host_tag():
                Path(entry.path).unlink(missing_ok=True)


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
    _recover_swaps(path.parent)  # a run killed midway into its folder is settled first
    if path.exists() and not path.is_dir():
        raise OptisimError(f"{path}: exists and is not a directory")
    _check_can_create(path.parent)
    return path


def check_resumable_folder(path: str | Path) -> Path:
    """Fail early unless ``path`` can be a folder a verb writes in place and resumes into
    (a cache of finished work): absent, empty, or carrying :data:`MARKER`. Give it the
    marker with :func:`mark_output_folder` before writing."""
    path = Path(path)
    for folder in (path.parent, path):  # runs killed midway into it or its folder are settled first
        _recover_swaps(folder)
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
    _recover_swaps(path.parent)  # a run killed midway into its folder is settled first
    _check_replaceable(path, overwrite)
    _check_can_create(path.parent)
    return path


def check_output_file(path: str | Path, *, overwrite: bool = False, suffix: str | None = None,
                      option: str = "--out") -> Path:
    """Fail early unless ``path`` can be written: a writable folder, and no file there
    unless ``overwrite``; ``suffix`` (e.g. ``".exr"``) is the required extension."""
    path = Path(path)
    _recover_swaps(path.parent)  # a run killed midway into its folder is settled first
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
    new with old, nor an old one lost because its partner could not be written. Files
    written together share a folder."""
    paths = [Path(p) for p in paths]
    for p in paths:
        if p.is_dir():
            raise OptisimError(f"{p}: is a directory, expected a file path")
    if len(paths) > 1:
        if len({p.parent for p in paths}) > 1:
            raise ValueError("files written together must share a folder")
        with staged(paths[0].parent, [p.name for p in paths]) as stage:
            yield [stage / p.name for p in paths]
        return
    target = paths[0]
    with _unlinked(_temporary_sibling(target)) as tmp:
        if _inside_own_temporary(target):  # flushed with its folder
            target.parent.mkdir(parents=True, exist_ok=True)  # inside a folder this process made
            yield [tmp]
            os.replace(tmp, target)
            return
        ensure_writable_dir(target.parent)
        _clear_stale_siblings(target)
        yield [tmp]
        _durable(tmp)
        os.replace(tmp, target)  # one rename is atomic by itself
        _fsync(target.parent, folder=True)  # the rename itself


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
    _recover_swaps(folder)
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
    none: signals held, the old entries set aside first and put back if a rename fails.

    The targets share one folder, where a journal of the moves is written first, so that
    a run killed outright midway (SIGKILL, a power cut) is completed or undone by the next
    optisim command that writes there (:func:`_recover_swaps`): the old entries are never lost."""
    if not moves:
        return
    folder = moves[0][1].parent
    if any(target.parent != folder for _, target in moves):
        raise ValueError("the targets of one swap must share a folder")
    token = uuid.uuid4().hex[:8]
    olds = {target: target.with_name(f".{target.name}.old-{os.getpid()}-{token}")
            for _, target in moves if target.exists() or target.is_symlink()}
    journal = folder / f".optisim-swap-{socket.gethostname()}-{os.getpid()}-{token}.json"
    for source, _ in moves:
        if source is not None:
            _durable(source)
    with _signals_held():
        placed: list[Path] = []
        try:
            _write_journal(journal, folder, [(source, target, olds.get(target)) for source, target in moves])
            for target, old in olds.items():
                os.replace(target, old)
            for source, target in moves:
                if source is not None:
                    os.replace(source, target)
                    placed.append(target)
            _fsync(folder, folder=True)  # the renames themselves
        except BaseException:
            for target in placed:
                _remove(target)
            for target, old in olds.items():
                if old.exists() or old.is_symlink():
                    os.replace(old, target)
            for written in (journal, _journal_draft(journal)):
                written.unlink(missing_ok=True)
            raise
        for old in olds.values():
            _remove(old)
        journal.unlink(missing_ok=True)


#: A swap's journal, ``.optisim-swap-<host>-<pid>-<token>.json`` in the folder of its targets
#: (``.tmp`` added while it is written): the host and pid say whose it is even half-written.
_JOURNAL = re.compile(r"\.optisim-swap-(.+)-(\d+)-[0-9a-f]{8}\.json(\.tmp)?")


def _write_journal(journal: Path, folder: Path, moves: list[tuple[Path | None, Path, Path | None]]) -> None:
    """The moves, as names relative to ``folder``, written whole (a rename) before the first one."""
    def name(path: Path | None) -> str | None:
        return None if path is None else os.path.relpath(path, folder)

    record = {"moves": [[name(s), name(t), name(o)] for s, t, o in moves]}
    draft = _journal_draft(journal)
    draft.write_text(json.dumps(record) + "\n")
    _durable(draft)
    os.replace(draft, journal)
    _fsync(folder, folder=True)  # the journal is on the disk before the first move it records


def _journal_draft(journal: Path) -> Path:
    return journal.with_name(journal.name + ".tmp")


def _recover_swaps(folder: Path) -> None:
    """Settle the swaps into ``folder`` that a run killed outright (no handler runs) left
    midway, by their journals: with every new entry in place the swap had completed, and
    the old entries still set aside are removed; otherwise it is undone, the new entries
    taken out and the old ones put back where they were. Only a journal of this host, by a
    process that is gone, is acted on; a live writer's and another host's (a shared disk)
    stay."""
    try:
        journals = sorted(p for p in folder.iterdir() if _JOURNAL.fullmatch(p.name))
    except OSError:
        return
    for journal in journals:
        host, pid, writing = _JOURNAL.fullmatch(journal.name).groups()
        if host != socket.gethostname() or _running(int(pid)):
            continue
        if not writing:  # a journal half-written was killed before its first move
            try:
                moves = [tuple(None if n is None else folder / n for n in m)
                         for m in json.loads(journal.read_text())["moves"]]
            except (OSError, ValueError, TypeError, KeyError):
                continue
            _settle(moves, int(pid), folder)
        journal.unlink(missing_ok=True)


def _settle(moves: list[tuple[Path | None, Path, Path | None]], pid: int, folder: Path) -> None:
    """Complete or undo one killed swap (see :func:`_recover_swaps`)."""
    def present(path: Path | None) -> bool:
        return path is not None and (path.exists() or path.is_symlink())

    complete = all(source is None or (not present(source) and present(target)) for source, target, _ in moves)
    for source, target, old in moves:
        if not complete:
            if source is not None and not present(source) and present(target):
                _remove(target)  # the killed run's new entry
            if present(old) and not present(target):  # one made since by someone else stays
                os.replace(old, target)
        elif present(old):
            _remove(old)
    for source, _, _ in moves:  # what is left of the temporaries the sources were written in
        top = None if source is None else folder / Path(os.path.relpath(source, folder)).parts[0]
        if present(top) and _is_temporary_of(top, pid):
            _remove(top)


def _durable(path: Path) -> None:
    """Flush ``path`` (a file, or a folder with everything in it) to the disk. A rename may
    reach the disk before the data it names (ext4, XFS and btrfs promise no order), so what
    is renamed into place is flushed first. Only regular files and folders are opened (a
    link is left alone, and a pipe, whose open would wait for a writer); a missing path too."""
    if path.is_symlink() or not path.exists():
        return
    if not path.is_dir():
        if path.is_file():
            _fsync(path)
        return
    for root, _, files in os.walk(path):
        for name in files:
            entry = Path(root, name)
            if stat.S_ISREG(entry.lstat().st_mode):
                _fsync(entry)
        _fsync(Path(root), folder=True)


def _fsync(path: Path, *, folder: bool = False) -> None:
    """fsync ``path``. A file system that cannot (EINVAL, ENOTSUP: some network and virtual
    ones) is written as it allows; a failed flush (EIO, ENOSPC) fails the write."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if folder else 0))
    try:
        os.fsync(fd)
    except OSError as err:
        if err.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


def _inside_own_temporary(path: Path) -> bool:
    """``path`` lies inside a folder this process is building (:func:`atomic_dir`,
    :func:`staged`): nothing there is in place until the folder is, the folder's swap
    flushes all of it (:func:`_durable`), no one else's temporary can be in it and this
    process could write it, so a file written there needs neither the probe, the sweep nor
    flushes of its own (the sweep lists the folder, which grows with every file: a window's
    depth map of ``infer --exr``)."""
    return any(_is_temporary_of(folder, os.getpid()) for folder in path.parents)


def _is_temporary_of(path: Path, pid: int) -> bool:
    """``path`` is named as :func:`_temporary_sibling` names the temporaries of process ``pid``."""
    return temporary_name(".+", str(pid)).fullmatch(path.name) is not None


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
    _recover_swaps(path.parent)
    _check_replaceable(path, overwrite)
    ensure_writable_dir(path.parent)
    _clear_stale_siblings(path)
    tmp = _temporary_sibling(path)
    tmp.mkdir()
    try:
        mark_output_folder(tmp)
        yield tmp
        _check_replaceable(path, overwrite)  # it may have appeared while we worked
        _swap_together([(tmp, path)])
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def held(folder: str | Path, *, waiting: Callable[[str], None] | None = None) -> Iterator[None]:
    """Hold ``folder`` for this process while it writes there, so that two runs never write
    one folder at once: a lock file beside it, ``.NAME.optisim-lock``, locked with ``flock``, which
    the system releases however the process ends (a SIGKILL leaves no stale lock), and
    removed on release. Held by another process: fail with one line that names it, or,
    given ``waiting``, tell it that line once and wait for the lock."""
    folder = Path(folder)
    ensure_writable_dir(folder.parent)
    lock = folder.with_name(f".{folder.name}.optisim-lock")
    told = False
    while True:
        fd = os.open(lock, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                line = f"{folder}: another optisim run ({_lock_owner(fd)}) is writing there"
                if waiting is None:
                    raise OptisimError(f"{line}; wait for it to end or choose another --out") from None
                if not told:
                    waiting(f"{line}; waiting for it")
                    told = True
                fcntl.flock(fd, fcntl.LOCK_EX)
            if _same_file(fd, lock):  # else its holder removed it as we waited: lock the new one
                if not _is_lock(fd):  # a file of that name someone else made: neither emptied nor removed
                    raise OptisimError(f"{lock}: is not an optisim lock; move it away")
                break
        except BaseException:
            os.close(fd)
            raise
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps({"host": socket.gethostname(), "pid": os.getpid()}).encode())
        yield
    finally:
        lock.unlink(missing_ok=True)  # still held: a waiter finds its lock gone and takes a new one
        os.close(fd)


def _is_lock(fd: int) -> bool:
    """The locked file is empty or names its holder, as :func:`held` writes it (a holder
    killed outright leaves either)."""
    text = os.pread(fd, 4097, 0)
    if not text:
        return True
    try:
        owner = json.loads(text)
    except ValueError:
        return False
    return isinstance(owner, dict) and set(owner) == {"host", "pid"}


def _lock_owner(fd: int) -> str:
    try:
        owner = json.loads(os.pread(fd, 4096, 0))
        return f"pid {int(owner['pid'])} on {owner['host']}"
    except (OSError, ValueError, TypeError, KeyError):
        return "starting"


def _same_file(fd: int, path: Path) -> bool:
    try:
        here, there = os.fstat(fd), os.stat(path)
    except FileNotFoundError:
        return False
    return (here.st_dev, here.st_ino) == (there.st_dev, there.st_ino)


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
