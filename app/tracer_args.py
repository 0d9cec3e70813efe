"""Command-line options of the path tracer shared by the rendering commands."""
from __future__ import annotations

# tracer.integrator.SAMPLERS, repeated so that building the parser does not import the tracer.
SAMPLER_CHOICES = ("sobol", "independent")


def add_sampler_argument(p) -> None:
    p.add_argument("--sampler", choices=SAMPLER_CHOICES, default="sobol",
                   help="sobol: each pixel's samples stratified (Owen-scrambled Sobol) in the position "
                   "in the pixel and the first vertex's light and BSDF samples; independent: "
                   "independent random numbers everywhere (both unbiased) [default: sobol]")
