"""Atomic file output: write to a temporary name beside the target, rename when complete.

Every output logloc writes goes through ``atomic_path``: it checks the target can be
written before any work (one clear error naming the path, not a traceback at the end),
writes to ``.<name>.<random>.part`` in the target's folder, and renames it onto the target
only when complete. On any failure the temporary file, and any folder created for it, is
removed. A temporary file is held under an advisory lock while it is written, so the next
run of the same output can tell the parts a killed run left (unlocked) from those of a run
still writing, and removes only the former.

Outputs that belong together (localize's MCAP and its pose files) are written inside one
``output_group()``: each is renamed only when all of them are complete, and a failure of any
removes the temporaries of all.

An output that exists and is not a regular file is never replaced by a rename: a character
device (``/dev/null``) or a FIFO is written by streaming the complete temporary file into it
once the output is done (a FIFO must have a reader by then, or the run is refused rather than
left hanging); a block device or a socket is refused before any work.
"""

from __future__ import annotations

import contextlib
import contextvars
import errno
import fcntl
import logging
import os
import shutil
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path

from logloc.errors import UsageError

log = logging.getLogger(__name__)

# A name longer than this many bytes cannot be a file name on Linux/macOS file systems.
_NAME_MAX = 255
# Room the temporary name takes around the target's name (".", ".<8 random>.part").
_TMP_EXTRA = 1 + 1 + 8 + 5


class _Group:
    def __init__(self) -> None:
        self.pending: list[tuple[Path, Path]] = []  # (temporary, target) in the order opened


_GROUP: contextvars.ContextVar[_Group | None] = contextvars.ContextVar("logloc_output_group", default=None)


def special_kind(target: str | os.PathLike[str]) -> str | None:
    """What an existing output that is not a regular file (nor a folder) is, in words: 'a
    character device', 'a FIFO (named pipe)', 'a block device', 'a socket'; None otherwise."""
    try:
        mode = os.stat(target).st_mode
    except OSError:
        return None
    for test, words in ((stat.S_ISCHR, "a character device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                        (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return words
    return None


def is_stream(target: str | os.PathLike[str]) -> bool:
    """An output written by streaming into it, not by rename: a character device or a FIFO."""
    try:
        mode = os.stat(target).st_mode
    except OSError:
        return False
    return stat.S_ISCHR(mode) or stat.S_ISFIFO(mode)


def _open_stream(target: Path) -> int:
    """A write descriptor of a character device or FIFO, opened without waiting.

    Raises:
        UsageError: a FIFO no process reads (a blocking open would wait for one forever).
    """
    try:
        fd = os.open(target, os.O_WRONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except OSError as err:
        if err.errno == errno.ENXIO and stat.S_ISFIFO(os.stat(target).st_mode):
            raise UsageError(f"{target}: {special_kind(target)} that no process is reading; start its "
                             "reader first, or give a file name", path=target, kind="no-reader") from err
        if err.filename is None:
            err.filename = str(target)
        raise
    fcntl.fcntl(fd, fcntl.F_SETFL, fcntl.fcntl(fd, fcntl.F_GETFL) & ~os.O_NONBLOCK)
    return fd


def place(tmp: Path, target: Path, fd: int | None = None) -> None:
    """Put the complete temporary file ``tmp`` at ``target``: by rename onto a regular file (or
    none), by streaming its bytes into a character device or FIFO, which a rename would
    replace (through ``fd`` when the caller opened it already; it is closed here); ``tmp``
    is gone afterwards either way.

    Raises:
        UsageError: ``target`` is a FIFO no process reads.
        OSError: the rename or the write fails.
    """
    if fd is None and not is_stream(target):
        os.replace(tmp, target)
        return
    try:
        if fd is None:
            fd = _open_stream(target)
        with tmp.open("rb") as src, os.fdopen(os.dup(fd), "wb") as dst:
            shutil.copyfileobj(src, dst, 1 << 20)
    except OSError as err:
        if err.filename is None:
            err.filename = str(target)
        raise
    finally:
        if fd is not None:
            os.close(fd)
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()


def check_output(target: str | os.PathLike[str]) -> Path:
    """Refuse, before any work, an output path that cannot be written.

    Raises:
        UsageError: the path is a folder, a block device or a socket, its name is too long,
            its parent is a file, or the folder (or the nearest existing folder above a missing
            one) is not writable; a character device or FIFO that is not writable.
    """
    target = Path(target)
    kind = special_kind(target)
    if kind is not None:
        if not is_stream(target):
            raise UsageError(f"{target}: is {kind}, not a file; logloc writes outputs only to files, "
                             "character devices and FIFOs", path=target, kind="not-a-file")
        if not os.access(target, os.W_OK):
            raise UsageError(f"{target}: {kind} that is not writable", path=target, kind="not-writable")
        return target  # streamed into (see place): its name and folder do not matter
    name_bytes = len(os.fsencode(target.name))
    if name_bytes + _TMP_EXTRA > _NAME_MAX:
        raise UsageError(f"{target}: file name too long ({name_bytes} bytes; at most {_NAME_MAX - _TMP_EXTRA})",
                         path=target, kind="name-too-long")
    if target.is_dir():
        raise UsageError(f"{target}: is a folder; give a file name for the output", path=target, kind="is-folder")
    parent = target.parent
    while not parent.exists():
        if parent.parent == parent:
            break
        parent = parent.parent
    if not parent.is_dir():
        raise UsageError(f"{target}: {parent} is a file, not a folder", path=target, kind="parent-is-file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise UsageError(f"{target}: folder {parent} is not writable", path=target, kind="not-writable")
    return target


def remove_stale_parts(target: Path) -> None:
    """Delete ``.<name>.*.part`` files beside ``target`` that no live run holds."""
    folder = target.parent
    if not folder.is_dir():
        return
    for p in folder.glob(f".{target.name}.*.part"):
        try:
            fd = os.open(p, os.O_RDONLY)
        except OSError:
            continue
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            os.close(fd)  # a run still writing it
            continue
        try:
            p.unlink()
            log.info("removed %s, left by an interrupted run", p)
        except OSError:
            pass
        finally:
            os.close(fd)


def _make_parents(folder: Path) -> list[Path]:
    """Create ``folder`` and missing parents; the ones created, deepest first."""
    missing: list[Path] = []
    p = folder
    while not p.exists():
        missing.append(p)
        if p.parent == p:
            break
        p = p.parent
    for m in reversed(missing):
        try:
            m.mkdir()
        except FileExistsError:
            if not m.is_dir():
                raise
    return missing


@contextlib.contextmanager
def atomic_path(target: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto ``target`` on success.

    On any exception the temporary file (and any folder created for it) is removed and
    ``target`` is left untouched, so a failed run never leaves a half-written output behind.
    Inside ``output_group()`` the rename waits for the group to complete.

    Raises:
        UsageError: the target cannot be written (see ``check_output``).
        OSError: the disk fills up or another system error while writing.
    """
    target = check_output(target)
    stream = is_stream(target)
    # a device's folder (/dev) is no place for a temporary: it goes to the system's
    created = [] if stream else _make_parents(target.parent)
    if not stream:
        remove_stale_parts(target)
    tmp: Path | None = None
    fd = -1
    try:
        fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part",
                                        dir=None if stream else target.parent)
        fcntl.flock(fd, fcntl.LOCK_EX)
        tmp = Path(tmp_name)
        group = _GROUP.get()
        if group is not None:
            group.pending.append((tmp, target))
        # mkstemp makes the file private (0600); give the output the usual umask-based mode.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        yield tmp
        if group is not None:
            tmp = None  # the group renames it with the others
        else:
            place(tmp, target)
            tmp = None
    except BaseException as err:
        if isinstance(err, OSError) and err.filename is None:
            err.filename = str(target)  # a failed write() names no file: say which output
        if tmp is not None:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        for folder in created:
            with contextlib.suppress(OSError):
                folder.rmdir()
        raise
    finally:
        if fd >= 0:
            os.close(fd)


@contextlib.contextmanager
def output_group() -> Iterator[None]:
    """Outputs written inside appear together: renamed in the order they were opened once
    all are complete; on any failure every temporary of the group is removed and no target
    is touched."""
    if _GROUP.get() is not None:  # already inside a group: it is the outer one's
        yield
        return
    group = _Group()
    token = _GROUP.set(group)
    try:
        yield
    except BaseException:
        for tmp, _ in group.pending:
            with contextlib.suppress(FileNotFoundError):
                tmp.unlink()
        raise
    finally:
        _GROUP.reset(token)
    # Devices and FIFOs are opened first: a FIFO nobody reads fails the group before any
    # output is in place.
    fds: dict[int, int] = {}
    try:
        for i, (_, target) in enumerate(group.pending):
            if is_stream(target):
                fds[i] = _open_stream(target)
        for i, (tmp, target) in enumerate(group.pending):
            place(tmp, target, fds.pop(i, None))
    except BaseException:
        for fd in fds.values():
            os.close(fd)
        for rest, _ in group.pending:
            with contextlib.suppress(FileNotFoundError):
                rest.unlink()
        raise


def os_error_line(err: OSError) -> str:
    """One line for an environment error: the path and what is wrong with it."""
    what = err.strerror or str(err)
    if err.errno == errno.ENOSPC:
        what = "no space left on the device"
    where = err.filename if err.filename is not None else ""
    if err.filename2 is not None:
        where = f"{where} -> {err.filename2}"
    return f"{where}: {what}" if where else what


@contextlib.contextmanager
def atomic_folder(target: Path) -> Iterator[Path]:
    """A temporary folder beside ``target`` (made with the umask's mode, as ``mkdir`` would)
    that replaces ``target`` when the block succeeds; on failure the temporary folder is
    removed and an existing ``target`` is left as it was. Callers check first that an existing
    ``target`` may be replaced (an earlier output of theirs).

    Raises:
        UsageError: ``target`` is a device, FIFO or socket (a folder output cannot go there).
    """
    kind = special_kind(target)
    if kind is not None:
        raise UsageError(f"{target}: is {kind}; this output is a folder: give a folder name",
                         path=target, kind="not-a-folder")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)
    try:
        yield tmp
        if target.exists():
            old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
            os.replace(target, old / "previous")
            try:
                os.replace(tmp, target)
            except BaseException:
                os.replace(old / "previous", target)
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
