"""Command-line options of the path tracer shared by the rendering commands (`pic render`,
`view`, `bench`; `pic speed` takes the sampler)."""
from __future__ import annotations

# tracer.integrator.SAMPLERS, repeated so that building the parser does not import the tracer.
SAMPLER_CHOICES = ("sobol", "independent")
CLASSIFICATION_CHOICES = ("pure", "first-lobe")


def add_sampler_argument(p) -> None:
    p.add_argument("--sampler", choices=SAMPLER_CHOICES, default="sobol",
                   help="sobol: each pixel's samples stratified (Owen-scrambled Sobol) in the position "
                   "in the pixel and the first vertex's light and BSDF samples; independent: "
                   "independent random numbers everywhere (both unbiased) [default: sobol]")


def add_path_arguments(p) -> None:
    """--max-bounces, --classification and --sampler; check them with :func:`check_path_arguments`."""
    p.add_argument("--max-bounces", dest="max_bounces", type=int, default=4,
                   help="indirect bounces (Cycles' convention; Mitsuba max_depth = this + 2) [default: 4]")
    p.add_argument("--classification", choices=CLASSIFICATION_CHOICES, default="pure",
                   help="pure: the paper's classes with hybrid H; first-lobe: Cycles-style passes, H empty")
    add_sampler_argument(p)


def check_path_arguments(args) -> None:
    """UsageError (one line, exit 2) for values argparse lets through."""
    from .cli import UsageError

    if args.max_bounces < 0:
        raise UsageError("--max-bounces must be >= 0")
