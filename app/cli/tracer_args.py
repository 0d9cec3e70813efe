"""Command-line options of the path tracer shared by the rendering commands (`pic render`,
`view`, `bench`; `pic speed` takes the sampler and --max-bounces; `render`, `view`, `stimuli`
and `observe` take --seed).  One flag, one definition, one check."""
from __future__ import annotations

# tracer.integrator.SAMPLERS, repeated so that building the parser does not import the tracer.
SAMPLER_CHOICES = ("sobol", "independent")
CLASSIFICATION_CHOICES = ("pure", "first-lobe")
DEFAULT_MAX_BOUNCES = 4


def add_sampler_argument(p) -> None:
    p.add_argument("--sampler", choices=SAMPLER_CHOICES, default="sobol",
                   help="sobol: each pixel's samples stratified (Owen-scrambled Sobol) in the position "
                   "in the pixel and the first vertex's light and BSDF samples; independent: "
                   "independent random numbers everywhere (both unbiased) [default: sobol]")


def add_max_bounces_argument(p, prefix: str = "") -> None:
    p.add_argument("--max-bounces", dest="max_bounces", type=int, default=DEFAULT_MAX_BOUNCES,
                   help=f"{prefix}indirect bounces, 0 to 4096 (Cycles' convention; Mitsuba max_depth = this + 2) "
                   f"[default: {DEFAULT_MAX_BOUNCES}]")


def add_seed_argument(p, help: str = "RNG seed (renders are reproducible)") -> None:
    p.add_argument("--seed", type=int, default=0, help=f"{help}; 0 to 2^63 - 1 [default: 0]")


def add_path_arguments(p) -> None:
    """--max-bounces, --classification and --sampler; check them with :func:`check_path_arguments`."""
    add_max_bounces_argument(p)
    p.add_argument("--classification", choices=CLASSIFICATION_CHOICES, default="pure",
                   help="pure: the paper's classes with hybrid H; first-lobe: Cycles-style passes, H empty")
    add_sampler_argument(p)


def check_max_bounces(args) -> None:
    """UsageError (one line, exit 2) for a --max-bounces outside what the tracer takes."""
    from tracer.integrator import MAX_BOUNCES

    from ..errors import UsageError

    if not 0 <= args.max_bounces <= MAX_BOUNCES:
        raise UsageError(f"--max-bounces must lie in [0, {MAX_BOUNCES}], got {args.max_bounces}")


def check_seed(args) -> None:
    """UsageError (one line, exit 2) for a --seed outside the range the RNG takes."""
    from tracer.rng import MAX_SEED

    from ..errors import UsageError

    if not 0 <= args.seed <= MAX_SEED:
        raise UsageError(f"--seed must lie in [0, 2^63 - 1 = {MAX_SEED}], got {args.seed}")


def check_path_arguments(args) -> None:
    """UsageError (one line, exit 2) for values argparse lets through."""
    check_max_bounces(args)


def print_compile_notice(args) -> None:
    """One line on stderr, unless --quiet, before a trace that compiles the kernels (numba's
    disk cache holds none for these sources), so that a first run's wait is explained."""
    import sys

    from tracer.render import kernels_cached

    if not getattr(args, "quiet", False) and kernels_cached() is False:
        print("compiling kernels (first run only: under a minute on two cores; cached for later runs) ...",
              file=sys.stderr)
