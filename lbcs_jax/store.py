"""Files the tool writes: atomic, fingerprinted, verified on load, one writer per folder.

Every stored array file (sweep chunks and inputs, tuning checkpoints) is written to a temporary
file in the same folder and moved into place with :func:`os.replace`, so a reader sees either the
old file or the new one, never half of one (an interrupted write leaves at most a ``.NAME.*.tmp`` file,
which nothing reads). Files that belong to a computation carry its :func:`fingerprint` and are
checked with :func:`load_npz`: a file that cannot be read, lacks a field or belongs to other inputs
raises :class:`StoredFileError`, a ``ValueError`` whose one-line message names the file and the
reason, and callers recompute what they can (sweep chunks) or refuse with an instruction.
:class:`FolderLock` keeps two runs from writing into one folder at once.
"""

import hashlib
import json
import os
import socket
import tempfile
import time
import zipfile
from pathlib import Path

import numpy as np


class StoredFileError(ValueError):
    """A stored file that cannot be used: unreadable, incomplete or written for other inputs."""


class StoredFileWarning(UserWarning):
    """A stored file was found damaged or foreign and is being recomputed."""


def fingerprint(meta, *arrays) -> str:
    """Hex SHA-256 (first 32 digits) of ``meta`` (JSON-serialisable) and the arrays' dtype, shape and bytes."""
    h = hashlib.sha256(json.dumps(meta, sort_keys=True, default=str).encode())
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a))
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def _atomic_write(path, mode: str, write) -> None:
    """Call ``write(f)`` on a unique temporary file in ``path``'s folder (0644, like a file written in
    place), fsync it and move it over ``path`` with ``os.replace``; the temporary never outlives the call.
    An ``OSError`` (disk full, permissions) is raised again, of its type and errno, naming ``path``."""
    path = Path(path)
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")  # no two share one
        os.fchmod(fd, 0o644)
        tmp = Path(tmp)
        with os.fdopen(fd, mode, **({} if "b" in mode else {"encoding": "utf-8"})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as exc:  # e.g. disk full: name the file, which "[Errno 28] ..." does not
        err = type(exc)(f"cannot write {path}: {exc.strerror or exc}")
        err.errno = exc.errno
        raise err from None
    finally:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)


def atomic_savez(path, **arrays) -> None:
    """``np.savez(path, **arrays)`` through a temporary file in the same folder and ``os.replace``."""
    _atomic_write(path, "wb", lambda f: np.savez(f, **arrays))


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    _atomic_write(path, "w", lambda f: f.write(text))


def jsonable(obj):
    """``obj`` as plain JSON values: numpy/JAX scalars and arrays become Python numbers and lists,
    tuples become lists, and every non-finite float (NaN, ±inf) becomes ``None`` (JSON ``null``), so
    that ``json.dumps(..., allow_nan=False)`` writes strict JSON that any parser reads."""
    if isinstance(obj, dict):
        return {
            (k if isinstance(k, str | int) and not isinstance(k, bool) else str(k)): jsonable(v) for k, v in obj.items()
        }
    if isinstance(obj, list | tuple):
        return [jsonable(v) for v in obj]
    if isinstance(obj, bool | np.bool_):
        return bool(obj)
    if isinstance(obj, int | np.integer):
        return int(obj)
    if isinstance(obj, float | np.floating):
        f = float(obj)
        return f if np.isfinite(f) else None
    if obj is None or isinstance(obj, str):
        return obj
    if isinstance(obj, np.ndarray) or hasattr(obj, "__array__"):
        a = np.asarray(obj)
        return jsonable(a.tolist() if a.dtype != object else list(a))
    return str(obj)


def provenance() -> dict:
    """Versions of lbcs_jax and the packages its numbers depend on, Python and the platform, for the
    summaries the tool writes (a number is only reproducible with the code that made it)."""
    import platform
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": platform.python_version(), "platform": platform.platform()}
    for pkg in ("lbcs_jax", "jax", "jaxlib", "diffrax", "equinox", "optax", "numpy"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            out[pkg] = None
    return out


def write_json(path, obj, *, indent: int | None = 2) -> Path:
    """Write ``obj`` as strict JSON (:func:`jsonable`, ``allow_nan=False``), atomically; return the path."""
    atomic_write_text(path, json.dumps(jsonable(obj), indent=indent, allow_nan=False) + "\n")
    return Path(path)


def load_npz(path, *, fields=(), fingerprint_value: str | None = None) -> dict:
    """Load a stored ``.npz`` fully into memory and check it (no pickles are ever loaded).

    Args:
        path: the file.
        fields: names that must be present.
        fingerprint_value: if given, the file's ``fingerprint`` entry must equal it.

    Returns:
        dict name → numpy array.

    Raises:
        StoredFileError: naming ``path``: unreadable (truncated, not a zip, holds objects), a missing
            field, or a fingerprint of other inputs.
    """
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise
    except (OSError, EOFError, ValueError, KeyError, zipfile.BadZipFile) as exc:
        reason = str(exc).split("\n")[0] or type(exc).__name__
        raise StoredFileError(f"{path} cannot be read ({type(exc).__name__}: {reason})") from None
    missing = [f for f in (*fields, *(("fingerprint",) if fingerprint_value else ())) if f not in data]
    if missing:
        raise StoredFileError(f"{path} lacks {', '.join(missing)} (written by another version or damaged)")
    if fingerprint_value is not None and str(data["fingerprint"]) != fingerprint_value:
        raise StoredFileError(
            f"{path} belongs to other inputs (fingerprint {data['fingerprint']} != {fingerprint_value})"
        )
    return data


class FolderLock:
    """An exclusive claim on a folder for one run: ``with FolderLock(d): ...``.

    An advisory ``fcntl.flock`` on the file ``.lock`` in the folder (it stays there; the lock is what
    counts, and the kernel drops it when the holding process ends, however it ends, so a killed run
    leaves no stale claim). The file records the holder's host, pid and start time, for the message a
    second run gets: :class:`StoredFileError` naming the holder. Local file systems only: on network
    file systems ``flock`` may not be exclusive across machines.
    """

    def __init__(self, folder):
        self.path = Path(folder) / ".lock"
        self._fd = None

    def __enter__(self):
        import fcntl

        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                owner = json.loads(os.pread(fd, 4096, 0).decode() or "{}")
            except (OSError, ValueError):
                owner = {}
            os.close(fd)
            raise StoredFileError(
                f"{self.path.parent} is in use by another run (pid {owner.get('pid', '?')} on "
                f"{owner.get('host', '?')}); wait for it to finish"
            ) from None
        me = json.dumps({"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()})
        os.ftruncate(fd, 0)
        os.pwrite(fd, me.encode(), 0)
        self._fd = fd
        return self

    def __exit__(self, *exc):
        if self._fd is not None:
            os.close(self._fd)  # releases the lock
            self._fd = None
        return False
