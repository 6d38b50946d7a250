"""Atomic file writing: write to a temporary file in the target folder, then ``os.replace``; and the output rule.

One mechanism serves every writer of the project: :func:`atomic_path` yields a temporary path (same folder, same
suffix, so that writers which infer the format from the extension work) that replaces the target only when the
block completes, and is removed otherwise. :func:`atomic_open` and the ``atomic_write_*`` helpers build on it.

* The written file gets the mode a plain ``open()`` would give it: that of the file it replaces, else
  ``0o666 & ~umask`` (``mkstemp`` alone creates 0600).
* Temporary files are named ``.NAME.morpho-tmp-PID-XXXXXXXX.SUFFIX``. One left behind by a killed process (older
  than this process, and its process gone) is removed the next time the same target is written.
* Output rule (used by the ``morpho`` commands): inside :func:`output_policy`, every atomic write is checked by
  :func:`check_output`: a command never writes over one of its inputs (same resolved path or same file), and an
  existing file is replaced only with ``force`` (or when this command itself wrote it earlier). The policy's
  :meth:`OutputPolicy.claim` checks the planned files and folders before anything is written.
"""
import contextlib
import contextvars
import os
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["atomic_path", "atomic_open", "atomic_write_text", "atomic_write_bytes", "output_policy",
           "check_output", "OutputPolicy", "TMP_TAG"]

#: marker in the names of the temporary files of :func:`atomic_path`
TMP_TAG = ".morpho-tmp-"
_PROCESS_START = time.time()
_UMASK_LOCK = threading.Lock()


def _umask():
    """The process umask (read from /proc where possible, so that it is never changed, even briefly)."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError, IndexError):
        pass
    with _UMASK_LOCK:
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _pid_alive(pid):
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True
    return True


def _remove_stale_temporaries(path):
    """Remove ``.NAME.morpho-tmp-PID-*`` files beside ``path`` left by a process that is gone (or by an earlier
    process with this one's pid), older than this process."""
    prefix = f".{path.name}{TMP_TAG}"
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    for e in entries:
        if not e.name.startswith(prefix):
            continue
        try:
            pid = int(e.name[len(prefix):].split("-", 1)[0])
            old = e.stat(follow_symlinks=False).st_mtime < _PROCESS_START
        except (ValueError, OSError):
            continue
        if old and (pid == os.getpid() or not _pid_alive(pid)):
            with contextlib.suppress(OSError):
                os.unlink(e.path)


@contextlib.contextmanager
def atomic_path(path):
    """Yield a temporary file path beside ``path`` (same suffix); on success it replaces ``path``, on error it is
    removed. The parent folder is created when missing; see the module docstring for modes, leftovers and the
    output rule."""
    path = Path(path)
    check_output(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _remove_stale_temporaries(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}{TMP_TAG}{os.getpid()}-",
                               suffix=path.suffix or ".tmp")
    try:
        try:
            mode = os.stat(path).st_mode & 0o7777
        except OSError:
            mode = 0o666 & ~_umask()
        os.fchmod(fd, mode)
    finally:
        os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


@contextlib.contextmanager
def atomic_open(path, mode="w", **kwargs):
    """Open a temporary file beside ``path``; on success it is flushed to disk and replaces ``path`` atomically,
    on error it is removed."""
    with atomic_path(path) as tmp:
        with open(tmp, mode, **kwargs) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_text(path, text, encoding="utf-8"):
    """Write ``text`` atomically (no newline translation)."""
    with atomic_open(path, "w", encoding=encoding, newline="") as fh:
        fh.write(text)


def atomic_write_bytes(path, data):
    """Write ``data`` (bytes) atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


# ------------------------------------------------------------------------------------------------ output rule
_POLICY = contextvars.ContextVar("morpho_output_policy", default=None)


def _key(path):
    return os.path.realpath(os.path.abspath(os.fspath(path)))


class OutputPolicy:
    """The output rule of one command: its inputs are never written, existing files only with ``force``.

    Parameters
    ----------
    inputs : iterable of path
        Files (or folders) the command reads.
    force : bool
        Whether existing output files may be replaced.
    """

    def __init__(self, inputs=(), force=False):
        self.force = bool(force)
        self.inputs = {}
        for p in inputs:
            if p is None:
                continue
            p = os.fspath(p)
            try:
                st = os.stat(p)
                ident = (st.st_dev, st.st_ino)
            except OSError:
                ident = None
            self.inputs[_key(p)] = (p, ident)
        self.written = set()

    def input_of(self, path):
        """The input that ``path`` would overwrite (same resolved path or same file), else None."""
        k = _key(path)
        if k in self.inputs:
            return self.inputs[k][0]
        try:
            st = os.stat(path)
        except OSError:
            return None
        for p, ident in self.inputs.values():
            if ident == (st.st_dev, st.st_ino):
                return p
        return None

    def _refuse_file(self, path, written_here=False):
        """Raise unless the output file ``path`` may be written: never an input, never over a folder, over an
        existing file only with ``force`` (or when this command wrote it itself, ``written_here``)."""
        inp = self.input_of(path)
        if inp is not None:
            raise ValueError(f"refusing to write {os.fspath(path)}: it is an input of this command ({inp}); "
                             f"choose another output (--force never overwrites an input)")
        if os.path.isdir(path):
            raise IsADirectoryError(f"output {os.fspath(path)} is an existing folder, not a file")
        if not self.force and not written_here and os.path.lexists(path):
            raise FileExistsError(f"output {os.fspath(path)} exists; pass --force to overwrite it")

    def check_file(self, path):
        """Raise unless ``path`` may be written now; record it as written by this command."""
        k = _key(path)
        self._refuse_file(path, written_here=k in self.written)
        self.written.add(k)

    def claim(self, files=(), folders=()):
        """Check every planned output before anything is written.

        ``files`` are output files; ``folders`` are report folders owned by the command: one that exists and is
        not empty needs ``force`` (then files of the same names are replaced, other files are left alone).
        The same path twice, an input among the outputs or a file where a folder is wanted is an error.
        """
        files = [os.fspath(f) for f in files if f is not None]
        folders = [os.fspath(f) for f in folders if f is not None]
        keys = [_key(p) for p in files + folders]
        dup = sorted({p for p, k in zip(files + folders, keys) if keys.count(k) > 1})
        if dup:
            raise ValueError(f"the same output path is given twice: {', '.join(dup)}")
        for d in folders:
            inp = self.input_of(d)
            if inp is not None:
                raise ValueError(f"refusing to write into {d}: it is an input of this command ({inp})")
            if os.path.exists(d) and not os.path.isdir(d):
                raise FileExistsError(f"output folder {d} exists and is a file; choose another output")
            if os.path.isdir(d) and any(os.scandir(d)) and not self.force:
                raise FileExistsError(f"output folder {d} exists and is not empty; pass --force to write into it "
                                      f"(files of the same names are replaced, other files are left alone)")
        for f in files:
            self._refuse_file(f)
        return self


@contextlib.contextmanager
def output_policy(inputs=(), force=False):
    """Apply the output rule (:class:`OutputPolicy`) to every atomic write inside the block; yields the policy."""
    pol = OutputPolicy(inputs, force)
    token = _POLICY.set(pol)
    try:
        yield pol
    finally:
        _POLICY.reset(token)


def active_policy():
    """The :class:`OutputPolicy` of the enclosing :func:`output_policy` block, or None."""
    return _POLICY.get()


@contextlib.contextmanager
def no_output_policy():
    """Suspend the active output rule inside the block (for a command's own bookkeeping files, such as an export
    manifest that every export replaces)."""
    token = _POLICY.set(None)
    try:
        yield
    finally:
        _POLICY.reset(token)


def check_output(path):
    """Apply the active output rule (if any) to a file about to be written."""
    pol = _POLICY.get()
    if pol is not None:
        pol.check_file(path)
