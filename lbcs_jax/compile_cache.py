"""JAX's persistent compilation cache for the ``lbcs`` commands and the study scripts: a second run of a
command does not compile again."""

import os
from pathlib import Path

CACHE_ENV = "LBCS_CACHE_DIR"
"""Environment variable naming the folder of JAX's persistent compilation cache for CLI runs
(default ``$XDG_CACHE_HOME/lbcs_jax/jax``, else ``~/.cache/lbcs_jax/jax``; ``off`` disables it)."""


def compile_cache_dir() -> Path | None:
    """The folder of the CLI's compilation cache (:data:`CACHE_ENV`), or None when it is off."""
    d = os.environ.get(CACHE_ENV, "").strip()
    if d.lower() == "off":
        return None
    if d:
        return Path(d).expanduser()
    return Path(os.environ.get("XDG_CACHE_HOME") or "~/.cache").expanduser() / "lbcs_jax" / "jax"


def enable_compile_cache() -> None:
    """Use JAX's persistent compilation cache in :func:`compile_cache_dir` (the CLI and the studies).

    A second run of a command or a study script then does not compile again.

    A cache folder that cannot be created is not an error: the run compiles as without a cache."""
    path = compile_cache_dir()
    if path is None:
        return
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError:
        return
    import jax

    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
