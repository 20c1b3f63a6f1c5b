"""The chunk store of a sweep folder: ``chunks/inputs.npz`` (the inputs and their fingerprint) and one
``chunks/chunk_XXXXX.npz`` per chunk of rows, each carrying the fingerprint and its row range, so that
a sweep resumes from what is stored and never mixes in chunks of other inputs or of other code
(:data:`~lbcs_jax.rows.ROW_SCHEMA`).
"""

import json
import warnings
import zipfile
from pathlib import Path
from typing import NamedTuple

import jax
import numpy as np

from .integrators import integrator_of
from .params import Params
from .rows import ROW_SCHEMA, SweepResult
from .simulate import Settings
from .store import StoredFileError, StoredFileWarning, atomic_savez, fingerprint, load_npz


class SweepJob(NamedTuple):
    """A sweep's checked inputs: the states (n, 12), the per-sample parameters, the horizon, the settings
    of the run and of its verification partner (or None), and the chunking (``chunk_size``, ``lanes``);
    what the chunk store fingerprints and the driver computes."""

    x0s: np.ndarray
    pb: Params
    t1: float
    settings: Settings
    vs: Settings | None
    chunk_size: int
    lanes: int | None

    @property
    def n(self) -> int:
        """The number of samples."""
        return self.x0s.shape[0]

    def rows(self, c: int) -> tuple[int, int]:
        """The rows ``[lo, hi)`` of chunk ``c``."""
        return c * self.chunk_size, min((c + 1) * self.chunk_size, self.n)


def chunk_path(chunk_dir: Path, c: int) -> Path:
    """Where chunk ``c`` of a sweep folder's ``chunks/`` is stored."""
    return chunk_dir / f"chunk_{c:05d}.npz"


def inputs_meta(job: SweepJob) -> dict:
    """What a sweep's rows depend on besides its states and parameters, as JSON: the row schema, t1,
    the settings, the chunking (part of the fingerprint, so a folder's chunks are of these inputs)."""
    inputs = {
        "row_schema": [ROW_SCHEMA, *SweepResult._fields],
        "t1": job.t1,
        "settings": job.settings._asdict(),
        "verify": job.vs and job.vs._asdict(),
        "chunk_size": job.chunk_size,
        "lanes": job.lanes,
    }
    if job.lanes is not None and any(not integrator_of(x).implicit for x in (job.settings, job.vs) if x):
        # Rows of explicit methods in lanes moved by rounding when their step was unrolled.
        inputs["explicit_step"] = "unrolled"
    return inputs


def open_inputs(chunk_dir: Path, job: SweepJob) -> str:
    """Fingerprint of the sweep's inputs; refuse a folder that holds a different sweep.

    ``inputs.npz`` records the inputs (for reading and for this check). If it is missing or cannot
    be read it is written anew: every chunk carries the fingerprint itself, so chunks of another
    sweep are still recognised (and recomputed) one by one.
    """
    leaves = [np.asarray(a) for a in jax.tree_util.tree_leaves(job.pb)]
    meta = json.dumps(inputs_meta(job))
    fp = fingerprint(meta, job.x0s, *leaves)
    f = chunk_dir / "inputs.npz"
    try:
        z = load_npz(f, fields=("meta", "x0s"))
    except FileNotFoundError:
        z = None
    except StoredFileError as exc:
        warnings.warn(f"{exc}; writing it anew (the chunks are checked one by one)", StoredFileWarning, stacklevel=3)
        z = None
    if z is not None:
        if "fingerprint" in z:
            same = str(z["fingerprint"]) == fp
        else:  # written before inputs carried a fingerprint: compare the inputs themselves
            same = (
                str(z["meta"]) == meta
                and z["x0s"].shape == job.x0s.shape
                and np.array_equal(z["x0s"], job.x0s)
                and all(f"p{i}" in z and np.array_equal(z[f"p{i}"], a) for i, a in enumerate(leaves))
            )
        if not same:
            hint = "use another output folder (--out, out_dir) or delete it"
            raise ValueError(f"{chunk_dir} holds chunks of a different sweep; {hint}")
        if "fingerprint" in z:
            return fp
    atomic_savez(f, fingerprint=fp, x0s=job.x0s, meta=np.asarray(meta), **{f"p{i}": a for i, a in enumerate(leaves)})
    return fp


def load_chunk(chunk_dir: Path, c: int, job: SweepJob, fp: str) -> SweepResult | None:
    """Chunk ``c`` if it is stored, readable and belongs to these inputs and rows; else None
    (a damaged or foreign file is named in a :class:`~lbcs_jax.store.StoredFileWarning`)."""
    path = chunk_path(chunk_dir, c)
    if not path.exists():
        return None
    lo, hi = job.rows(c)
    try:
        z = load_npz(path, fields=(*SweepResult._fields, "rows"), fingerprint_value=fp)
        if z["rows"].tolist() != [lo, hi] or any(len(z[f]) != hi - lo for f in SweepResult._fields):
            raise StoredFileError(f"{path} holds rows {z['rows'].tolist()}, not chunk {c}'s [{lo}, {hi})")
    except StoredFileError as exc:
        warnings.warn(f"{exc}; recomputing chunk {c}", StoredFileWarning, stacklevel=4)
        return None
    return SweepResult(*(z[f] for f in SweepResult._fields))


def stored_chunk_size(chunk_dir: Path) -> int | None:
    """The chunk size recorded in a sweep folder's inputs.npz (None if there is none or it cannot be
    read: :func:`open_inputs` then says so, and checks the whole file against the sweep's fingerprint,
    which includes the chunk size). Reads the ``meta`` entry alone: the file also holds every x0 and
    parameter, which :func:`open_inputs` loads once."""
    try:
        with np.load(chunk_dir / "inputs.npz", allow_pickle=False) as z:
            size = json.loads(str(z["meta"]))["chunk_size"]
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile):
        return None
    return size if isinstance(size, int) and size >= 1 else None


def save_chunk(chunk_dir: Path, c: int, job: SweepJob, fp: str, res: SweepResult) -> None:
    """Write chunk ``c``'s rows atomically, with the sweep's fingerprint ``fp`` and its own row range: a
    chunk file cannot be mistaken for another's."""
    lo, hi = job.rows(c)
    atomic_savez(chunk_path(chunk_dir, c), fingerprint=fp, rows=np.asarray([lo, hi]), **res._asdict())
