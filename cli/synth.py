"""``c3dsim synth OUT.c3d``: write a synthetic rowing-ergometer recording."""

from __future__ import annotations

import argparse
from pathlib import Path

from cli.common import BadInput, UsageError
from services.c3d.write import C3DWriteError
from services.synth import (
    DRIVE_FRACTION,
    InvalidPerturbation,
    Perturbation,
    SynthError,
    parse_perturbation,
    perturb,
    synth_rowing,
    write_synth,
)


def _perturbation(text: str) -> Perturbation:
    try:
        return parse_perturbation(text)
    except InvalidPerturbation as exc:
        # argparse turns this into a usage error naming the option.
        raise argparse.ArgumentTypeError(str(exc)) from exc


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = commands.add_parser(
        "synth",
        help="write a synthetic rowing-ergometer recording",
        description="Write a plausible, deterministic rowing-ergometer recording "
        "(14 markers, handle to ankles, Catch events) as a C3D file.",
        # The perturbation module's docstring is the reference for --perturb.
        epilog=(perturb.__doc__ or "").replace("``", ""),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("output", type=Path, metavar="OUT.c3d")
    parser.add_argument(
        "--strokes", metavar="N", type=int, default=10, help="number of strokes (10)"
    )
    parser.add_argument(
        "--rate", metavar="HZ", type=float, default=100.0, help="frame rate in Hz (100)"
    )
    parser.add_argument(
        "--stroke-rate", metavar="SPM", type=float, default=28.0, help="strokes per minute (28)"
    )
    parser.add_argument(
        "--noise",
        metavar="MM",
        type=float,
        default=0.0,
        help="SD of Gaussian noise per coordinate, mm (0)",
    )
    parser.add_argument(
        "--gaps",
        metavar="FRACTION",
        type=float,
        default=0.0,
        help="fraction of samples missing, in runs (0)",
    )
    parser.add_argument(
        "--variability",
        metavar="F",
        type=float,
        default=0.0,
        help="relative SD of each stroke's period and posture, up to 0.1 (0)",
    )
    parser.add_argument(
        "--drive-fraction",
        metavar="F",
        type=float,
        default=DRIVE_FRACTION,
        help="the drive's share of each stroke, 0.2..0.6 (1/3: drive:recovery 1:2)",
    )
    parser.add_argument(
        "--perturb",
        type=_perturbation,
        action="append",
        default=[],
        metavar="SPEC",
        help="shift:MARKER:DX,DY,DZ | delay:S | late-arms:F | spikes:N:MM[:alternate] "
        "(repeatable; see below)",
    )
    parser.add_argument("--seed", metavar="N", type=int, default=0, help="random seed (0)")
    parser.add_argument(
        "--units", choices=("mm", "cm", "m"), default="mm", help="POINT:UNITS to store (mm)"
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    try:
        synth = synth_rowing(
            strokes=args.strokes,
            rate_hz=args.rate,
            stroke_rate_spm=args.stroke_rate,
            noise_mm=args.noise,
            gap_fraction=args.gaps,
            variability=args.variability,
            drive_fraction=args.drive_fraction,
            perturbations=args.perturb,
            seed=args.seed,
        )
        write_synth(args.output, synth, units=args.units)
    except (SynthError, C3DWriteError) as exc:
        raise UsageError(str(exc)) from exc
    except OSError as exc:
        raise BadInput(f"{args.output}: {exc.strerror or exc}") from exc
    print(
        f"wrote {args.output}: {synth.frames} frames at {synth.rate_hz:g} Hz, "
        f"{len(synth.labels)} markers, {len(synth.events)} Catch events"
    )
    return 0
