"""The strict checks of what a command is given: config values, the memory a run would need, the output folder.

The typed reader shared by ``lbcs sweep`` (:mod:`lbcs_jax.sweep_config`), ``lbcs tune``
(:mod:`lbcs_jax.tune_config`) and the CLI flags (:mod:`lbcs_jax.cli`); every refusal is a one-line
``ValueError`` naming the key:

- booleans are not numbers, and numbers are not booleans (``t1 = true``, ``verify = 1`` are refused);
- integers must be TOML integers (``n = 64.0``, ``seed = 1e20`` are refused); floats may be written as
  integers (``t1 = 60``); every float must be finite (``inf``/``nan`` are refused everywhere);
- lists must have the documented length and element type; tables must be tables (``params = 3`` is
  refused); state names in ``coords`` must be distinct;
- seeds are integers in [0, 2³² − 1] (one PRNG key word); ``settings.max_steps`` is at most 2³¹ − 1;
- the memory a run would allocate (a lower bound of what it needs) is checked against this machine's
  physical memory (``os.sysconf``) before anything is allocated (:func:`check_memory`).

It also reads TOML files (:func:`read_toml`, :func:`load_validated`) and checks the output folder before
a run (:func:`prepare_out_dir`).
"""

import errno
import math
import os
import re
import tomllib
from pathlib import Path

import numpy as np

from .params import PARAM_SHAPES, STATE_NAMES, make_params
from .simulate import SOLVER_NAMES, Settings

_PARAM_KEYS = set(make_params.__kwdefaults__)
_PARAM_SHAPES = {name: shape for group in PARAM_SHAPES.values() for name, shape in group.items()}

SEED_MAX = 2**32 - 1
"""Largest seed a config accepts (seeds are one uint32 PRNG word, 0 … 2³² − 1)."""
MAX_STEPS_MAX = 2**31 - 1
"""Largest ``settings.max_steps`` a config or ``--max-steps`` accepts."""
_INT_MAX = 2**63 - 1  # anything larger cannot be stored in an int64 array


# ---- the strict typed reader -------------------------------------------------------------------


def show_value(v) -> str:
    """``repr(v)`` cut to 60 characters: how a config error quotes the value it refuses (shared with
    :mod:`lbcs_jax.tune_config`, whose errors read the same)."""
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def fail(key, msg, label: str = "config key"):
    """Raise the one-line ``ValueError`` of a refused value: ``{label} '{key}': {msg}`` (shared with
    :mod:`lbcs_jax.sweep_config`, whose own tables refuse values in the same words)."""
    raise ValueError(f"{label} {key!r}: {msg}")


def need(cond, key, msg):
    """Raise ``ValueError`` naming config key ``key`` with ``msg`` unless ``cond`` holds (the strict
    reader's check, shared with :mod:`lbcs_jax.tune_config`)."""
    if not cond:
        fail(key, msg)


def reject_unknown(section: dict, allowed: set, where: str):
    """Raise ``ValueError`` naming every key of ``section`` not in ``allowed`` (prefixed ``where``): a
    misspelt key is an error, never ignored (shared with :mod:`lbcs_jax.tune_config`)."""
    bad = sorted(set(section) - allowed)
    if bad:
        raise ValueError(
            f"unknown config key(s) {', '.join(repr(f'{where}{k}') for k in bad)}; allowed: {sorted(allowed)}"
        )


def _bounds_text(gt=None, ge=None, lt=None, le=None) -> str:
    parts = [
        f"{op} {v:g}" if isinstance(v, float) else f"{op} {v}" for op, v in ((">", gt), (">=", ge)) if v is not None
    ]
    parts += [
        f"{op} {v:g}" if isinstance(v, float) else f"{op} {v}" for op, v in (("<", lt), ("<=", le)) if v is not None
    ]
    return " and ".join(parts)


def _in_bounds(v, gt=None, ge=None, lt=None, le=None) -> bool:
    return (gt is None or v > gt) and (ge is None or v >= ge) and (lt is None or v < lt) and (le is None or v <= le)


def check_table(v, key, label: str = "config key") -> dict:
    """``v`` must be a TOML table (a dict)."""
    if not isinstance(v, dict):
        fail(key, f"must be a table ([{key}] or {key} = {{...}}), got {show_value(v)}", label)
    return v


def check_bool(v, key, label: str = "config key") -> bool:
    """``v`` must be ``true`` or ``false`` (not a number or a string)."""
    if not isinstance(v, bool):
        fail(key, f"must be true or false, got {show_value(v)}", label)
    return v


def check_str(v, key, choices=None, label: str = "config key") -> str:
    """``v`` must be a string, one of ``choices`` when given."""
    if not isinstance(v, str) or (choices is not None and v not in choices):
        want = "a string" if choices is None else "one of " + ", ".join(repr(c) for c in choices)
        fail(key, f"must be {want}, got {show_value(v)}", label)
    return v


def check_int(v, key, *, gt=None, ge=None, lt=None, le=None, label: str = "config key") -> int:
    """``v`` must be an integer (not a boolean, not a float such as ``1e9`` or ``64.0``) within the bounds
    (and within int64)."""
    ok = not isinstance(v, bool) and isinstance(v, int | np.integer)
    if not ok and isinstance(v, float | np.floating) and math.isfinite(v) and float(v).is_integer():
        # e.g. 1e3 or 64.0: the value may be in range, the type is what is wrong
        fail(
            key,
            f"must be an integer, got the float {show_value(v)} (write it without a decimal point or exponent)",
            label,
        )
    too_big = ok and le is None and int(v) > _INT_MAX
    if not ok or too_big or not _in_bounds(int(v), gt, ge, lt, le):
        b = _bounds_text(gt, ge, lt, _INT_MAX if too_big else le)
        fail(key, f"must be an integer{' ' + b if b else ''}, got {show_value(v)}", label)
    return int(v)


def check_number(v, key, *, gt=None, ge=None, lt=None, le=None, label: str = "config key") -> float:
    """``v`` must be a finite number (an integer is accepted; a boolean, NaN or ±inf is not) within the bounds."""
    ok = not isinstance(v, bool) and isinstance(v, int | float | np.integer | np.floating)
    if ok:
        try:
            f = float(v)
        except OverflowError:  # an integer beyond float range
            ok = False
        else:
            ok = math.isfinite(f) and _in_bounds(f, gt, ge, lt, le)
    if not ok:
        b = _bounds_text(gt, ge, lt, le)
        fail(key, f"must be a finite number{' ' + b if b else ''}, got {show_value(v)}", label)
    return f


def check_list(v, key, item, length=None, min_length=1, label: str = "config key") -> list:
    """``v`` must be a list (of ``length`` items, or at least ``min_length``); ``item(x, key)`` checks and
    converts each item; a bad item is reported as ``key: item i ...``."""
    n_ok = isinstance(v, list) and (len(v) == length if length is not None else len(v) >= min_length)
    if not n_ok:
        want = f"{length} item(s)" if length is not None else f"at least {min_length} item(s)"
        fail(key, f"must be a list of {want}, got {show_value(v)}", label)
    out = []
    for i, x in enumerate(v):
        try:
            out.append(item(x, key))
        except ValueError as exc:
            msg = str(exc).split(": ", 1)[-1]
            fail(key, f"item {i} {msg}", label)
    return out


def check_seed(v, key, label: str = "config key") -> int:
    """A PRNG seed: an integer in [0, :data:`SEED_MAX`]."""
    return check_int(v, key, ge=0, le=SEED_MAX, label=label)


def check_state_names(v, key, length=None, label: str = "config key") -> list:
    """A list of distinct state names (``x`` … ``r``)."""
    names = check_list(v, key, lambda x, k: x, length=length, label=label)
    for c in names:
        if not isinstance(c, str) or c not in STATE_NAMES:
            fail(key, f"unknown state name {show_value(c)}; valid: {list(STATE_NAMES)}", label)
    dup = sorted({c for c in names if names.count(c) > 1})
    if dup:
        fail(key, f"state names must be distinct, {', '.join(map(repr, dup))} given more than once", label)
    return names


def physical_memory() -> int | None:
    """This machine's physical memory in bytes (``os.sysconf``), or ``None`` where unknown."""
    try:
        n = os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (AttributeError, OSError, ValueError):
        return None
    return n if n > 0 else None


def check_memory(nbytes: int, what: str, keys, label: str = "config key") -> None:
    """Refuse, naming ``keys``, a run whose allocation estimate exceeds the physical memory."""
    avail = physical_memory()
    if avail is not None and nbytes > avail:
        names = ", ".join(repr(k) for k in keys)
        plural = "s" if len(keys) > 1 else ""
        raise ValueError(
            f"{label}{plural} {names}: {what} would allocate about {nbytes / 2**30:.3g} GiB, more than the "
            f"{avail / 2**30:.3g} GiB of memory of this machine; make them smaller"
        )


def read_toml(path) -> dict:
    """Parse a TOML file (a leading UTF-8 byte-order mark is ignored); a syntax or encoding error is a
    one-line ``ValueError`` naming the file (``OSError`` such as ``FileNotFoundError`` propagates unchanged)."""
    with open(path, "rb") as f:
        data = f.read()
    try:  # "utf-8-sig": a byte-order mark, as some Windows editors write, is dropped
        return tomllib.loads(data.decode("utf-8-sig"))
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a UTF-8 text file") from None
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{path}: invalid TOML: {exc}") from None


def load_validated(path, validate) -> dict:
    """``validate(read_toml(path))``, its ``ValueError`` prefixed with the file's path (one line)."""
    cfg = read_toml(path)
    try:
        return validate(cfg)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def check_scenario(v, key: str = "scenario") -> int:
    """The paper's scenario: the integer 1 or 2."""
    if isinstance(v, bool) or not isinstance(v, int) or v not in (1, 2):
        fail(key, f"must be 1 or 2 (paper Tables 1 and 2), got {show_value(v)}")
    return v


def check_settings_table(
    st, base: Settings, key: str = "settings", exclude=(), *, label: str = "config key", sep: str = "."
) -> Settings:
    """Type-check a ``[settings]`` table field by field (the type of each field's default in
    :class:`~lbcs_jax.Settings`; ``newton_rtol``/``newton_atol`` are numbers), then its ranges.

    Errors name ``{label} '{key}{sep}{field}'`` (a config key ``settings.rtol``; the CLI's option
    ``--set rtol``)."""
    st = check_table(st, key)
    reject_unknown(st, set(Settings._fields) - set(exclude), f"{key}.")
    vals = {}
    for k, v in st.items():
        d, kk = getattr(Settings(), k), f"{key}{sep}{k}"
        if isinstance(d, str):
            vals[k] = check_str(v, kk, list(SOLVER_NAMES) if k == "solver" else None, label=label)
        elif isinstance(d, int):
            vals[k] = check_int(v, kk, le=MAX_STEPS_MAX if k == "max_steps" else None, label=label)
        else:
            vals[k] = check_number(v, kk, label=label)
    try:  # a Settings checks itself
        return base._replace(**vals)
    except ValueError as exc:
        raise ValueError(f"{label} {key!r}: {exc}") from None


def check_params_table(params, key: str = "params") -> dict:
    """A ``[params]`` table of :func:`~lbcs_jax.make_params` keywords: a finite number for a scalar,
    a list of the right length of finite numbers for a vector (ranges are checked by make_params)."""
    params = check_table(params, key)
    reject_unknown(params, _PARAM_KEYS, f"{key}.")
    out = {}
    for k, v in params.items():
        shape = _PARAM_SHAPES[k]
        if shape == ():
            out[k] = check_number(v, f"{key}.{k}")
        else:
            out[k] = check_list(v, f"{key}.{k}", check_number, length=shape[0])
    return out


_GAIN_KEY = re.compile(r"^([A-Za-z_]\w*)(?:\[(\d+)\])?$")


def check_gains_table(gains, key: str = "gains") -> dict:
    """A ``[gains]`` table: ``"delta[2]" = [low, high]`` (one entry of a vector gain; ``eps = [low, high]``
    for the scalar), log-uniform with 0 < low < high."""
    gains = check_table(gains, key)
    shapes = PARAM_SHAPES["gains"]
    out = {}
    for k, v in gains.items():
        kk = f"{key}.{k}"
        m = _GAIN_KEY.match(k)
        if m is None or m.group(1) not in shapes:
            fail(kk, f"must name a gain, e.g. 'delta' or 'delta[2]', of {sorted(shapes)}")
        name, idx, shape = m.group(1), m.group(2), shapes[m.group(1)]
        if shape and idx is None:
            fail(kk, f"{name} has {shape[0]} entries: name one, e.g. '{name}[0]' … '{name}[{shape[0] - 1}]'")
        if idx is not None and not (shape and int(idx) < shape[0]):
            fail(kk, f"index out of range: {name} has {shape[0] if shape else 'no'} entries")
        lo, hi = check_list(v, kk, lambda x, k_: check_number(x, k_, gt=0), length=2)
        need(lo < hi, kk, f"must be [low, high] with 0 < low < high, got {show_value(v)}")
        out[k] = [lo, hi]
    return out


# ---- the output folder ----------------------------------------------------------------------


def prepare_out_dir(path, created: list | None = None) -> Path:
    """Create the output folder ``path`` if needed and check that a file can be written and removed
    there (before any integration). Folders this call creates are appended to ``created`` (deepest
    first), also when it fails, so a caller can remove them if they stay empty.

    Raises:
        ValueError: ``path`` is empty.
        OSError: it cannot be created (an existing file, a read-only place, permissions, a symbolic
            link to nowhere: :func:`broken_symlink`) or written.
    """
    if not str(path).strip():
        raise ValueError("the output folder must be named (got an empty path)")
    out = Path(path)
    p = out.absolute()
    missing = []
    while not p.exists() and not p.is_symlink() and p != p.parent:
        missing.append(p)
        p = p.parent
    if created is not None:
        created.extend(missing)
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"cannot use {str(path)!r} as the output folder: it exists and is not a folder")
    broken = broken_symlink(out)
    if broken is not None:
        raise FileNotFoundError(f"cannot create the output folder {str(path)!r}: {broken}")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise type(exc)(f"cannot create the output folder {str(path)!r}: {exc.strerror or exc}") from None
    probe = out / f".lbcs-write-probe-{os.getpid()}"
    try:
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise type(exc)(f"cannot write to the output folder {str(path)!r}: {exc.strerror or exc}") from None
    return out


def broken_symlink(path) -> str | None:
    """Why ``path`` cannot be created as a folder because it, or a folder above it, is a symbolic
    link that leads nowhere (``"'L' is a symbolic link to 'T', which does not exist"`` or ``"... that
    loops"``); None when there is no such link."""
    p = Path(path).absolute()
    for q in (p, *p.parents):
        if not q.is_symlink() or q.exists():
            continue
        try:
            q.stat()
        except OSError as exc:
            if exc.errno == errno.ELOOP:
                return f"{str(q)!r} is a symbolic link that loops (to {os.readlink(q)!r})"
        return f"{str(q)!r} is a symbolic link to {os.readlink(q)!r}, which does not exist"
    return None


def remove_empty_dirs(created) -> None:
    """Remove the folders in ``created`` (and empty folders inside them) that are empty; never a file."""
    for top in created:
        top = Path(top)
        if not top.is_dir():
            continue
        for root, _, _ in os.walk(top, topdown=False):
            try:
                os.rmdir(root)  # only succeeds on an empty folder
            except OSError:
                pass
