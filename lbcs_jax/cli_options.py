"""The numerics options of the ``lbcs`` commands: ``--rtol``, ``--atol``, ``--max-steps``, ``--n-save``,
``--solver``, ``--formulation``, ``--lateral`` and ``--set KEY=VALUE``, checked (one-line errors, as bad input)
and turned into a :class:`~lbcs_jax.Settings` (:func:`settings_from`)."""

import argparse

from .formulation import FORMULATIONS
from .simulate import LATERAL_MODES, SOLVER_NAMES, Settings, lateral_fits
from .sweep_config import MAX_STEPS_MAX, check_int, check_memory, check_number, check_settings_table

DEFAULT_FLAGS = Settings()
"""The settings whose fields are the numerics options' defaults where a command names no others."""


def opt_number(v, flag, **bounds) -> float:
    """``v`` of option ``flag`` as a checked number (one-line ``ValueError`` outside ``bounds``)."""
    return check_number(v, flag, label="option", **bounds)


def check_t1(v, flag: str = "--t1") -> None:
    """Refuse a horizon option that is not a number > 0 (None: not given)."""
    if v is not None:
        opt_number(v, flag, gt=0)


def check_settings_flags(args) -> None:
    """The numerics options: finite tolerances > 0, integer step cap and save count, memory."""
    opt_number(args.rtol, "--rtol", gt=0)
    opt_number(args.atol, "--atol", gt=0)
    check_int(args.max_steps, "--max-steps", ge=1, le=MAX_STEPS_MAX, label="option")
    check_int(args.n_save, "--n-save", ge=2, label="option")
    check_memory(args.n_save * 12 * 8 * 4, "the saved trajectory", ["--n-save"], label="option")


def add_settings_args(p: argparse.ArgumentParser, defaults: Settings = DEFAULT_FLAGS, formulation: bool = True) -> None:
    g = p.add_argument_group("numerics (see docs/guide.md: outcome labels)")
    g.add_argument(
        "--solver",
        choices=SOLVER_NAMES,
        default=None,
        help=f"solver (default {defaults.solver}; with --formulation natural, kvaerno5)",
    )
    g.add_argument("--rtol", type=float, default=defaults.rtol, help="relative tolerance (default %(default)g)")
    g.add_argument("--atol", type=float, default=defaults.atol, help="absolute tolerance (default %(default)g)")
    g.add_argument("--max-steps", type=int, default=defaults.max_steps, help="solver step cap (default %(default)d)")
    g.add_argument("--n-save", type=int, default=defaults.n_save, help="number of saved times (default %(default)d)")
    g.add_argument(
        "--lateral",
        choices=LATERAL_MODES,
        default=None,
        help="lateral motion inside the target crossings: full, or the mirror model (docs/numerics.md section 2; "
        f"crossing solvers only; default {defaults.lateral}, full with a diffrax --solver)",
    )
    if formulation:
        g.add_argument(
            "--formulation",
            choices=tuple(FORMULATIONS),
            default=defaults.formulation,
            help="coordinates (default %(default)s)",
        )
    g.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other lbcs_jax.Settings field, e.g. --set pcoeff=0.3 --set newton_rtol=1e-5 (repeatable; applied "
        "after the options above; VALUE as in a TOML [settings] table, 'none' for None)",
    )


def settings_from(args, defaults: Settings = DEFAULT_FLAGS) -> Settings:
    check_settings_flags(args)
    formulation = getattr(args, "formulation", defaults.formulation)
    try:  # a Settings checks itself; the lateral mode is decided after every --set (apply_set)
        s = defaults._replace(
            formulation=formulation,
            rtol=args.rtol,
            atol=args.atol,
            max_steps=args.max_steps,
            n_save=args.n_save,
            lateral="full",
        )
        if args.solver is not None:  # otherwise the formulation's default solver
            s = s._replace(solver=args.solver)
    except ValueError as exc:
        raise ValueError(f"numerics options: {exc}") from None
    s = apply_set(
        s, args.set, formulation=hasattr(args, "formulation"), lateral=args.lateral, default_lateral=defaults.lateral
    )
    if s.n_save != args.n_save:  # --n-save itself was checked with the other flags
        check_memory(s.n_save * 12 * 8 * 4, "the saved trajectory", ["--set n_save"], label="option")
    return s


def apply_set(
    s: Settings,
    pairs: list,
    *,
    formulation: bool = True,
    lateral: str | None = None,
    default_lateral: str | None = None,
) -> Settings:
    """``--set KEY=VALUE`` pairs on top of ``s``; VALUE is read as a TOML value (a bare word as a string).

    The lateral mode is decided once, after every pair, so the order of the pairs does not matter: the
    last ``--set lateral=``, else ``lateral`` (the --lateral flag), else ``default_lateral`` where the
    mirror model fits the final solver and formulation (crossing solver, barrier coordinates) and
    ``"full"`` where it does not, else ``s.lateral``. An explicit choice that does not fit is a one-line
    error.
    """
    import tomllib

    original, chosen, by_set = s.lateral, lateral, False
    s = s._replace(lateral="full")  # fits every solver while the pairs are applied
    for pair in pairs:  # in order: the last --set of a key wins
        key, eq, raw = pair.partition("=")
        key, raw = key.strip(), raw.strip()
        if not eq or not key or not raw:
            raise ValueError(f"option '--set': expected KEY=VALUE, got {pair!r}")
        if key not in Settings._fields or (key == "formulation" and not formulation):
            raise ValueError(f"option '--set': unknown setting {key!r}; valid: {', '.join(Settings._fields)}")
        if key == "lateral":
            chosen, by_set = (None if raw.lower() == "none" else raw), True
            continue
        if raw.lower() == "none":
            try:
                s = s._replace(**{key: None})
            except ValueError as exc:
                raise ValueError(f"option '--set {key}': {exc}") from None
            continue
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        s = check_settings_table({key: value}, s, key="--set", label="option", sep=" ")
    if chosen is None and not by_set:
        if default_lateral is None:
            chosen = original
        elif lateral_fits(s, default_lateral):  # the default where the final settings allow it
            return s._replace(lateral=default_lateral)
        else:
            chosen = "full"
    try:
        return s._replace(lateral=chosen)
    except ValueError as exc:
        raise ValueError(f"option '{'--set lateral' if by_set else '--lateral'}': {exc}") from None
