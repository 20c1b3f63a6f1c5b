"""Files the tool writes: atomic, fingerprinted, verified on load, one writer per folder.

Every stored array file (sweep chunks and inputs, tuning checkpoints) is written to a temporary
file in the same folder and moved into place with :func:`os.replace`, so a reader sees either the
old file or the new one, never half of one (an interrupted write leaves at most a ``.tmp`` file,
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


def atomic_savez(path, **arrays) -> None:
    """``np.savez(path, **arrays)`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp.npz")
    try:
        with open(tmp, "wb") as f:
            np.savez(f, **arrays)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w", encoding="utf-8") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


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


def write_json(path, obj, indent: int | None = 2) -> Path:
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


def _pid_alive(pid: int) -> bool:
    if pid <= 0:  # os.kill(0 or -1, ...) would address process groups, not one process
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class FolderLock:
    """An exclusive claim on a folder for one run: ``with FolderLock(d): ...``.

    The claim is a file ``.lock`` created with ``O_CREAT | O_EXCL`` (atomic on local file systems),
    holding the owner's host, pid and start time. A second run finds it and raises
    :class:`StoredFileError` naming the owner; a lock left by a process that no longer runs on this
    host is taken over (a killed run leaves one behind).
    """

    def __init__(self, folder):
        self.path = Path(folder) / ".lock"
        self._held = False

    def __enter__(self):
        me = {"host": socket.gethostname(), "pid": os.getpid(), "started": time.time()}
        for _ in range(2):
            try:
                fd = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    owner = json.loads(self.path.read_text())
                except (OSError, ValueError):
                    owner = {}
                stale = owner.get("host") == me["host"] and not _pid_alive(int(owner.get("pid", -1)))
                if stale:
                    self.path.unlink(missing_ok=True)
                    continue
                raise StoredFileError(
                    f"{self.path.parent} is in use by another run (pid {owner.get('pid', '?')} on "
                    f"{owner.get('host', '?')}); wait for it, or delete {self.path} if that run is gone"
                ) from None
            with os.fdopen(fd, "w") as f:
                json.dump(me, f)
            self._held = True
            return self
        raise StoredFileError(f"could not claim {self.path}")  # pragma: no cover (a race lost twice)

    def __exit__(self, *exc):
        if self._held:
            self.path.unlink(missing_ok=True)
            self._held = False
        return False
