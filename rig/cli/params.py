"""Option types of the command line: numbers that must be finite as well as in range (click's
FloatRange compares, and every comparison with NaN is false, so `--item-timeout nan` passed)."""

from __future__ import annotations

import math

import click


class FiniteFloat(click.FloatRange):
    """A float in [min, max] (either end open or absent, as click.FloatRange) that is not NaN or infinite."""

    def convert(self, value, param, ctx):
        number = click.FloatRange.convert(self, value, param, ctx)
        if not math.isfinite(number):
            self.fail(f"{value!r} is not a finite number", param, ctx)
        return number


POSITIVE_S = FiniteFloat(min=0, min_open=True)
"""A duration in seconds, > 0."""

parked_option = click.option(
    "--parked", is_flag=True,
    help="The base is back in its parking fixture: home even though the winch controller lost its position in an "
         "alarm (rig refuses otherwise).")
"""`rig capture` and `rig scan`: the operator's word that homing after a lost position is safe."""
