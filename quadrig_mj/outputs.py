"""Every file quadrig writes goes through here: checked early, written safely, renamed.

:func:`check_output` fails early (one line) when an output cannot be written or exists
without ``--force``. :class:`AtomicOutput` writes one output:

* the data go to a temporary file in the output's own directory that has no name at all
  where the file system allows it (``O_TMPFILE``: a process killed even by SIGKILL
  leaves nothing behind), else one created exclusively (``tempfile.mkstemp``:
  ``O_EXCL``, ``O_NOFOLLOW``, a unique random name ``.NAME.<random>.partial``, locked
  with ``flock`` while written; the next writer of that output removes such files
  left by killed writers); a symlink or a file planted at any name is never followed
  or overwritten, and two writers never share a temporary file;
* on success it is put in place atomically: without ``--force`` by ``os.link`` (which
  fails if the output appeared meanwhile; an unnamed file is linked through
  ``/proc/self/fd``), with ``--force`` by ``os.replace`` (an unnamed file is first
  linked at a temporary name), so an existing output is replaced only on success and
  only with ``--force``; two concurrent writers to one output either both succeed one
  after the other (``--force``) or the second gets "exists";
* on failure the temporary file is removed (an unnamed one just closed) and an existing
  output is left as it was.

``direct_if_new`` (the recorder) creates a *new* output exclusively at its final name
instead, so a killed run leaves its flushed part where the user asked for it, for
``quadrig recover``; an existing output (with ``--force``) still goes through a
temporary file.

:func:`check_distinct` refuses outputs that are the same file as each other or as an
input, through symlinks and hard links, before any work. Write errors carry the output's
path, so the CLI reports them as one line (``quadrig_mj.cli.main``).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import stat
import tempfile
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from quadrig_mj.errors import QuadrigError

#: Suffix of temporary files (``.NAME.<random>.partial``); they never replace anything.
PARTIAL_SUFFIX = ".partial"


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


_MODE = 0o666 & ~_umask()

#: A named temporary file (the fallback) older than this and not locked by a writer was
#: left by a killed one [s] (the age covers the instant between its creation and lock).
STALE_PARTIAL_S = 2.0


#: Whether an unnamed file can be linked into place, per file system (``st_dev``).
_LINKABLE: dict[int, bool] = {}


def _link_fd(fd: int, dest: str | os.PathLike[str]) -> None:
    """Hard-link open file ``fd`` at ``dest`` through ``/proc/self/fd`` (``linkat`` with
    ``AT_SYMLINK_FOLLOW``: CPython's ``os.link`` calls plain ``link``, which would link
    the magic symlink itself, unless a ``src_dir_fd`` is given)."""
    proc = os.open("/proc/self/fd", os.O_RDONLY | os.O_DIRECTORY | getattr(os, "O_CLOEXEC", 0))
    try:
        os.link(str(fd), dest, src_dir_fd=proc, follow_symlinks=True)
    finally:
        os.close(proc)


def _open_unnamed(parent: Path) -> int | None:
    """A write descriptor of a new file without a name in ``parent`` (``O_TMPFILE``), or
    None where the system or file system has none, or cannot link one into place
    (probed once per file system with a file of its own, linked and removed at once)."""
    flag = getattr(os, "O_TMPFILE", 0)
    if not flag or not os.path.isdir("/proc/self/fd"):
        return None
    try:
        fd = os.open(parent, flag | os.O_WRONLY | getattr(os, "O_CLOEXEC", 0), _MODE)
    except OSError:  # EOPNOTSUPP, EISDIR, EINVAL: not on this file system
        return None
    dev = os.fstat(fd).st_dev
    if dev not in _LINKABLE:
        probe = parent / f".quadrig-link-probe.{os.urandom(6).hex()}{PARTIAL_SUFFIX}"
        try:
            _link_fd(fd, probe)
            os.unlink(probe)
            _LINKABLE[dev] = True
        except OSError:
            _LINKABLE[dev] = False
            with contextlib.suppress(OSError):
                os.unlink(probe)
        if _LINKABLE[dev]:  # the probe gave the file a name: start a fresh one
            os.close(fd)
            return _open_unnamed(parent)
    if not _LINKABLE[dev]:
        os.close(fd)
        return None
    return fd


def remove_stale_partials(path: Path) -> list[Path]:
    """Remove the named temporary files of output ``path`` left by killed writers (regular
    files of this user, unlocked, older than :data:`STALE_PARTIAL_S`); returns them."""
    parent = path.parent if str(path.parent) else Path(".")
    prefix = f".{path.name[:64]}."
    gone = []
    try:
        names = [n for n in os.listdir(parent)
                 if n.startswith(prefix) and n.endswith(PARTIAL_SUFFIX)
                 and len(n) > len(prefix) + len(PARTIAL_SUFFIX)]
    except OSError:
        return gone
    for name in names:
        victim = parent / name
        try:
            fd = os.open(victim, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0)
                         | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NONBLOCK", 0))
        except OSError:  # a symlink (not ours), gone meanwhile, unreadable
            continue
        try:
            st = os.fstat(fd)
            if (not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid()
                    or time.time() - st.st_mtime < STALE_PARTIAL_S):
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:  # a live writer holds it
                continue
            if os.lstat(victim).st_ino == st.st_ino:
                os.unlink(victim)
                gone.append(victim)
        except OSError:
            pass
        finally:
            os.close(fd)
    return gone


def reason(e: OSError) -> str:
    """The human part of an OS error ("No space left on device")."""
    return e.strerror or str(e) or type(e).__name__


def check_output(path: str | os.PathLike[str], force: bool) -> Path:
    """Fail early (one line) if ``path`` cannot be written or exists without ``force``.

    Refused: a directory or any non-regular file (device, FIFO, socket) at ``path``,
    an existing file without ``force``, a missing or unwritable directory, a name
    longer than the file system allows.
    """
    p = Path(path)
    if not str(path):
        raise QuadrigError("output path is empty")
    try:
        lst = os.lstat(p)
    except FileNotFoundError:
        lst = None
    except OSError as e:  # ENAMETOOLONG, ENOTDIR, ELOOP, EACCES
        raise QuadrigError(f"cannot write {p}: {reason(e)}") from None
    if lst is not None:
        try:
            st = os.stat(p)
        except OSError:
            st = lst  # a dangling symlink: it exists, and would be replaced
        if stat.S_ISDIR(st.st_mode):
            raise QuadrigError(f"output {p} is a directory")
        if not stat.S_ISREG(st.st_mode) and not stat.S_ISLNK(st.st_mode):
            raise QuadrigError(f"output {p} exists and is not a regular file")
        if not force:
            raise QuadrigError(f"output {p} exists (use --force to overwrite)")
    parent = p.parent if str(p.parent) else Path(".")
    try:
        pst = os.stat(parent)
    except FileNotFoundError:
        raise QuadrigError(f"cannot write {p}: directory {parent} does not exist") from None
    except OSError as e:
        raise QuadrigError(f"cannot write {p}: {parent}: {reason(e)}") from None
    if not stat.S_ISDIR(pst.st_mode):
        raise QuadrigError(f"cannot write {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise QuadrigError(f"cannot write {p}: directory {parent} is not writable")
    try:
        name_max = os.pathconf(parent, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    if len(os.fsencode(p.name)) > name_max:
        raise QuadrigError(f"cannot write {p}: File name too long (more than {name_max} "
                           "bytes)")
    return p


def same_file(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    """``a`` and ``b`` name one file (symlinks, hard links, ``..`` all resolved)."""
    try:
        return os.path.samefile(a, b)
    except OSError:  # one of them does not exist (yet)
        return os.path.realpath(a) == os.path.realpath(b)


def check_distinct(outputs: Iterable[tuple[str, str | os.PathLike[str] | None]],
                   inputs: Iterable[tuple[str, str | os.PathLike[str] | None]] = ()) -> None:
    """Refuse (one line) outputs that are one file with each other or with an input.

    Each entry is ``(what, path)``, e.g. ``("--video", "x.mp4")``; ``None`` paths are
    skipped.
    """
    outs = [(w, p) for w, p in outputs if p is not None]
    ins = [(w, p) for w, p in inputs if p is not None]
    for i, (wa, a) in enumerate(outs):
        for wb, b in outs[i + 1:]:
            if same_file(a, b):
                raise QuadrigError(f"{wa} {a} and {wb} {b} are the same file")
        for wb, b in ins:
            if same_file(a, b):
                raise QuadrigError(f"{wa} {a} is the input {wb} {b}: write elsewhere")


class NamedFile:
    """A binary file whose write errors name it (``OSError.filename`` = the output)."""

    def __init__(self, f: IO[bytes], name: str) -> None:
        self._f, self.name = f, name

    def _err(self, e: OSError) -> OSError:
        return OSError(e.errno, reason(e), self.name)

    def write(self, data: Any) -> int:
        try:
            return self._f.write(data)
        except OSError as e:
            raise self._err(e) from None

    def flush(self) -> None:
        try:
            self._f.flush()
        except OSError as e:
            raise self._err(e) from None

    def close(self) -> None:
        try:
            self._f.close()
        except OSError as e:
            raise self._err(e) from None

    def __getattr__(self, name: str) -> Any:  # seek, tell, fileno, closed, ...
        return getattr(self._f, name)


class AtomicOutput:
    """One output file written safely (see the module docstring); a context manager.

    ``with AtomicOutput(path, force) as out: out.file.write(...)`` commits when the block
    ends normally and discards otherwise. Or call :meth:`commit` / :meth:`discard`.
    """

    def __init__(self, path: str | os.PathLike[str], force: bool, *,
                 direct_if_new: bool = False) -> None:
        self.path = check_output(path, force)
        self.force = force
        self.tmp: Path | None = None
        self._done = False
        fd = -1
        if direct_if_new:
            flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) \
                | getattr(os, "O_CLOEXEC", 0)
            try:
                fd = os.open(self.path, flags, 0o666)
            except FileExistsError:
                if not force:
                    raise QuadrigError(f"output {self.path} exists (use --force to "
                                       "overwrite)") from None
            except OSError as e:
                raise QuadrigError(f"cannot write {self.path}: {reason(e)}") from None
        self.unnamed = False
        if fd < 0:
            parent = self.path.parent if str(self.path.parent) else Path(".")
            unnamed = _open_unnamed(parent)
            if unnamed is not None:
                fd, self.unnamed = unnamed, True
            else:
                remove_stale_partials(self.path)
                try:
                    fd, name = tempfile.mkstemp(prefix=f".{self.path.name[:64]}.",
                                                suffix=PARTIAL_SUFFIX, dir=parent)
                    os.fchmod(fd, _MODE)
                    fcntl.flock(fd, fcntl.LOCK_EX)  # ours while we live (see above)
                except OSError as e:
                    raise QuadrigError(f"cannot write {self.path}: {reason(e)}") from None
                self.tmp = Path(name)
        self._ino = os.fstat(fd).st_ino
        self.file = NamedFile(os.fdopen(fd, "wb"), str(self.path))

    @property
    def written_path(self) -> Path | None:
        """Where the bytes are going right now: the temporary file, the output, or None
        (a file without a name)."""
        if self.unnamed:
            return None
        return self.tmp if self.tmp is not None else self.path

    def commit(self) -> Path:
        """Flush, sync and move the file into place; returns the output path."""
        if self._done:
            return self.path
        try:
            self.file.flush()
            try:
                os.fsync(self.file.fileno())
            except OSError as e:
                raise OSError(e.errno, reason(e), str(self.path)) from None
            if self.unnamed:
                self._link_into_place()
            self.file.close()
            if self.tmp is not None:
                self._move_into_place()
        except BaseException:
            self.discard()
            raise
        self._done = True
        return self.path

    def _link_into_place(self) -> None:
        """Give the unnamed file its name (the descriptor still open)."""
        if not self.force:
            try:
                _link_fd(self.file.fileno(), self.path)
            except FileExistsError:
                raise QuadrigError(f"output {self.path} exists (another writer created "
                                   "it; use --force to overwrite)") from None
            except OSError as e:
                raise OSError(e.errno, reason(e), str(self.path)) from None
            return
        # os.link never replaces: link at a fresh temporary name, then rename over
        parent = self.path.parent if str(self.path.parent) else Path(".")
        for _ in range(100):
            tmp = parent / f".{self.path.name[:64]}.{os.urandom(6).hex()}{PARTIAL_SUFFIX}"
            try:
                _link_fd(self.file.fileno(), tmp)
                break
            except FileExistsError:
                continue
            except OSError as e:
                raise OSError(e.errno, reason(e), str(self.path)) from None
        else:  # pragma: no cover - 100 random names taken
            raise QuadrigError(f"cannot write {self.path}: no free temporary name")
        try:
            os.replace(tmp, self.path)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise

    def _move_into_place(self) -> None:
        assert self.tmp is not None
        if self.force:
            os.replace(self.tmp, self.path)
            return
        try:
            os.link(self.tmp, self.path)  # atomic, and never replaces a file
        except FileExistsError:
            raise QuadrigError(f"output {self.path} exists (another writer created it; "
                               "use --force to overwrite)") from None
        except OSError:  # a file system without hard links: check, then rename
            if os.path.lexists(self.path):
                raise QuadrigError(f"output {self.path} exists (use --force to "
                                   "overwrite)") from None
            os.rename(self.tmp, self.path)
            return
        os.unlink(self.tmp)

    def discard(self, keep_direct: bool = False) -> None:
        """Close and remove what this writer created; never raises.

        ``keep_direct``: keep a new output written in place (a partial recording, to be
        recovered); a temporary file is always removed, so an old output stays intact.
        """
        if self._done:
            return
        self._done = True
        try:
            self.file.close()
        except Exception:  # noqa: BLE001 - the file is being thrown away
            pass
        if self.unnamed or (self.tmp is None and keep_direct):
            return  # an unnamed file is gone once closed
        victim = self.written_path
        try:
            if os.lstat(victim).st_ino == self._ino:  # still ours, not a replacement
                os.unlink(victim)
        except OSError:
            pass

    def __enter__(self) -> "AtomicOutput":
        return self

    def __exit__(self, exc_type: Any, *exc: Any) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def write_output(path: str | os.PathLike[str], data: bytes | str, force: bool) -> Path:
    """Write a whole (small) output at once through :class:`AtomicOutput`; text as UTF-8."""
    with AtomicOutput(path, force) as out:
        out.file.write(data.encode() if isinstance(data, str) else data)
    return out.path


def open_regular(path: str | os.PathLike[str], what: str = "file") -> Any:
    """Open ``path`` for binary reading if it is a regular file (else one-line error).

    Opened non-blocking first, so a FIFO or a device is refused without waiting for a
    writer; the type is checked on the open descriptor, so it cannot change in between.
    """
    p = Path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise QuadrigError(f"{p}: no such file") from None
    except IsADirectoryError:
        raise QuadrigError(f"{p} is a directory, not {what}") from None
    except OSError as e:
        raise QuadrigError(f"cannot read {p}: {e.strerror or e}") from None
    st = os.fstat(fd)
    if not stat.S_ISREG(st.st_mode):
        os.close(fd)
        kind = ("a directory" if stat.S_ISDIR(st.st_mode) else
                "a FIFO" if stat.S_ISFIFO(st.st_mode) else
                "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else
                "a socket" if stat.S_ISSOCK(st.st_mode) else "not a regular file")
        raise QuadrigError(f"{p} is {kind}, not {what}")
    if hasattr(os, "set_blocking"):
        os.set_blocking(fd, True)
    return os.fdopen(fd, "rb")


def read_text(path: str | os.PathLike[str], what: str, limit: int, *, name: str | None = None,
              utf8: str = "UTF-8") -> str:
    """The text of ``path``, a regular file (:func:`open_regular`, refused as not ``what``)
    of at most ``limit`` bytes, decoded as UTF-8. One-line errors name the file as ``name``
    (default: the path): "NAME is longer than the limit of LIMIT bytes", "NAME is not
    UTF8 (reason at byte k)"."""
    label = str(path) if name is None else name
    with open_regular(path, what) as f:
        raw = f.read(limit + 1)
    if len(raw) > limit:
        raise QuadrigError(f"{label} is longer than the limit of {limit} bytes "
                           "(quadrig_mj/limits.py)")
    try:
        return raw.decode()
    except UnicodeDecodeError as e:
        raise QuadrigError(f"{label} is not {utf8} ({e.reason} at byte {e.start})") from None
