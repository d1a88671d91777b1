"""Exceptions of the reconstruction engine. Expected failures (too few matches, a degenerate
pair) are *report data*, not exceptions; these are for broken inputs and misuse."""

from __future__ import annotations


class ReconstructError(Exception):
    """Root of every error raised by the `reconstruct` package."""


class InputError(ValueError, ReconstructError):
    """An input (image folder, stack, intrinsics file, video) is missing or malformed."""
