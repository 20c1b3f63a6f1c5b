"""Samplers of a sweep's starts and parameters: states placed around a base (:func:`place`), points in
a box (:func:`sample_box`: uniform, Latin hypercube, Gaussian), grids, log-uniform gains and per-sample
parameter columns. Pure numpy / ``jax.random``: no integration here.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

from .params import STATE_NAMES, Params


def _coord_index(coords) -> list[int]:
    idx = []
    for c in coords:
        if c not in STATE_NAMES:
            raise ValueError(f"unknown state coordinate {c!r}; valid: {STATE_NAMES}")
        idx.append(STATE_NAMES.index(c))
    return idx


def place(base_state, coords, values, params: Params | None = None, *, relative_to_target: bool = True):
    """States (n, 12): ``base_state`` with ``coords`` set to ``values`` (n, k).

    Position coordinates (x, y, z) are offsets from the target when ``relative_to_target``.
    """
    idx = _coord_index(coords)
    values = np.asarray(values, float).reshape(-1, len(idx))
    out = np.tile(np.asarray(base_state, float), (values.shape[0], 1))
    for j, i in enumerate(idx):
        shift = float(params.target.tau[i]) if (relative_to_target and i < 3 and params is not None) else 0.0
        out[:, i] = shift + values[:, j]
    return out


def _check_count(n) -> None:
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 1:
        raise ValueError(f"n must be a positive integer (number of samples), got {n!r}")


def sample_box(key, n: int, low, high, *, kind: str = "uniform") -> np.ndarray:
    """n points (n, k) in the box [low, high]: ``uniform``, ``lhs`` (Latin hypercube) or ``gaussian``
    (mean (low + high)/2, standard deviation (high − low)/4, i.e. the box is ±2σ). Seeded by ``key``."""
    _check_count(n)
    low, high = np.asarray(low, float), np.asarray(high, float)
    if low.shape != high.shape or low.ndim != 1:
        raise ValueError("low and high must be 1-D of equal length")
    if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))):
        raise ValueError(f"sampler box must be finite, got low={low.tolist()}, high={high.tolist()}")
    if np.any(high <= low):
        raise ValueError(f"empty sampler box: need high > low, got low={low.tolist()}, high={high.tolist()}")
    k = low.size
    if kind == "uniform":
        u = np.asarray(jax.random.uniform(key, (n, k)))
    elif kind == "lhs":
        k1, k2 = jax.random.split(key)
        perms = np.stack([np.asarray(jax.random.permutation(kk, n)) for kk in jax.random.split(k1, k)], axis=1)
        u = (perms + np.asarray(jax.random.uniform(k2, (n, k)))) / n
    elif kind == "gaussian":
        z = np.asarray(jax.random.normal(key, (n, k)))
        return (low + high) / 2 + z * (high - low) / 4
    else:
        raise ValueError(f"sampler kind must be uniform, lhs or gaussian, got {kind!r}")
    return low + u * (high - low)


def grid_2d(low, high, num) -> np.ndarray:
    """Regular grid over two coordinates: (num[0]·num[1], 2), row-major in the second coordinate."""
    a = np.linspace(low[0], high[0], num[0])
    b = np.linspace(low[1], high[1], num[1])
    A, B = np.meshgrid(a, b, indexing="ij")
    return np.stack([A.ravel(), B.ravel()], axis=1)


def sample_log_uniform(key, n: int, low: float, high: float) -> np.ndarray:
    """n values log-uniform in [low, high] (for gains spanning decades)."""
    _check_count(n)
    if not (0 < low < high < math.inf):
        raise ValueError(f"log-uniform needs 0 < low < high < inf, got {low}, {high}")
    u = np.asarray(jax.random.uniform(key, (n,)))
    return np.exp(np.log(low) + u * (np.log(high) - np.log(low)))


def set_param_column(pb: Params, field: str, values) -> Params:
    """Per-sample values for one parameter entry, ``field`` like ``"gains.delta[2]"`` or ``"gains.eps"``."""
    name, _, idx = field.partition("[")
    group, _, leaf = name.partition(".")
    sub = getattr(pb, group, None)
    if sub is None or leaf not in sub._fields:
        raise ValueError(f"unknown parameter {field!r}")
    arr = jnp.asarray(getattr(sub, leaf))
    values = jnp.asarray(values, jnp.float64)
    if idx:
        i = int(idx.rstrip("]"))
        if arr.ndim != 2 or not 0 <= i < arr.shape[1]:
            raise ValueError(f"index out of range in {field!r}")
        arr = arr.at[:, i].set(values)
    else:
        arr = jnp.broadcast_to(values, arr.shape)
    return pb._replace(**{group: sub._replace(**{leaf: arr})})
