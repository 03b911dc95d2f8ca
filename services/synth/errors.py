"""Why a synthetic recording could not be made."""

from __future__ import annotations


class SynthError(ValueError):
    """Options that do not describe a recording the model can produce."""


class InvalidSynthOptions(SynthError):
    """A count, rate or fraction outside what the model supports."""


class InvalidPerturbation(SynthError):
    """A perturbation that cannot be parsed or applied (unknown kind, marker, range)."""
