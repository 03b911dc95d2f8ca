"""Synthetic rowing-ergometer recordings, for tests, demos and checking the indicators."""

from services.synth.body import MARKERS, SEGMENTS, Rower
from services.synth.errors import InvalidPerturbation, InvalidSynthOptions, SynthError
from services.synth.perturb import (
    Delay,
    LateArms,
    Perturbation,
    Shift,
    Spikes,
    parse_perturbation,
)
from services.synth.rowing import SynthRecording, synth_rowing, write_synth
from services.synth.stroke import DRIVE_ARMS, DRIVE_FRACTION, DRIVE_LEGS, DRIVE_TRUNK

__all__ = [
    "DRIVE_ARMS",
    "DRIVE_FRACTION",
    "DRIVE_LEGS",
    "DRIVE_TRUNK",
    "MARKERS",
    "SEGMENTS",
    "Delay",
    "InvalidPerturbation",
    "InvalidSynthOptions",
    "LateArms",
    "Perturbation",
    "Rower",
    "Shift",
    "Spikes",
    "SynthError",
    "SynthRecording",
    "parse_perturbation",
    "synth_rowing",
    "write_synth",
]
