"""``c3dsim inspect FILE``: what was read from one C3D file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from cli.common import number, print_json, table
from services.c3d.recording import Recording


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = commands.add_parser(
        "inspect",
        help="show what a C3D file holds",
        description="Read one C3D file and show its frames, rate, units, markers and their "
        "gaps, events, set-aside points and reader warnings.",
    )
    parser.add_argument("file", type=Path, metavar="FILE")
    parser.add_argument(
        "--json", action="store_true", help="print Recording.summary() plus gap runs as JSON"
    )
    parser.set_defaults(run=run)


def gap_runs(missing: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Number of runs of missing frames and the longest run, per marker.

    ``missing`` is boolean ``(frames, markers)``; both results are ``(markers,)``.
    """
    frames, markers = missing.shape
    if frames == 0:
        return np.zeros(markers, dtype=np.intp), np.zeros(markers, dtype=np.intp)
    padded = np.zeros((frames + 2, markers), dtype=np.int8)
    padded[1:-1] = missing
    edges = np.diff(padded, axis=0)  # +1 where a run starts, -1 just after it ends
    runs = (edges == 1).sum(axis=0)
    longest = np.zeros(markers, dtype=np.intp)
    for column in range(markers):
        starts = np.flatnonzero(edges[:, column] == 1)
        ends = np.flatnonzero(edges[:, column] == -1)
        if starts.size:
            longest[column] = int((ends - starts).max())
    return runs, longest


def describe(recording: Recording) -> dict[str, Any]:
    """``Recording.summary()`` with each marker's gap runs and longest gap added."""
    summary = recording.summary()
    runs, longest = gap_runs(np.isnan(recording.positions_mm).any(axis=2))
    for marker, n, length in zip(summary["markers"], runs, longest, strict=True):
        marker["gap_runs"] = int(n)
        marker["longest_gap_frames"] = int(length)
    return summary


def run(args: argparse.Namespace) -> int:
    from cli.reading import read_recording  # on use, like compare's

    recording = read_recording(args.file)
    summary = describe(recording)
    if args.json:
        print_json(summary)
    else:
        print("\n".join(render(summary, path=args.file)))
    return 0


def _or_dash(value: str | None) -> str:
    return value if value else "-"


def render(summary: dict[str, Any], *, path: Path) -> list[str]:
    info = summary["info"]
    rate = summary["rate_hz"]
    duration = summary["frames"] / rate if rate > 0 else None
    software = " ".join(v for v in (info["software"], info["software_version"]) if v)
    analog = f"{info['analog_channels']} channels"
    if info["analog_channels"]:
        analog += f" at {number(info['analog_rate_hz'], 'g')} Hz"
    lines = [
        f"file         {path}",
        f"frames       {summary['frames']} from frame {summary['first_frame']}, "
        f"{number(rate, 'g')} Hz ({number(duration, '.2f')} s)",
        f"units        {_or_dash(summary['units'])}",
        f"format       {info['processor']} processor, {info['storage']} storage",
        f"made by      {_or_dash(info['manufacturer'])} / {_or_dash(software)}",
        f"subjects     {_or_dash(', '.join(info['subjects']))}",
        f"analog       {analog}",
        f"read with    {info['reader']} {info['reader_version']}".rstrip(),
    ]

    markers = summary["markers"]
    lines += ["", f"markers ({len(markers)})"]
    if markers:
        rows = [
            [
                m["label"],
                str(m["missing_frames"]),
                str(m["gap_runs"]),
                str(m["longest_gap_frames"]),
            ]
            for m in markers
        ]
        lines += table(["label", "missing frames", "gaps", "longest gap"], rows)

    events = summary["events"]
    lines += ["", f"events ({len(events)})"]
    if events:
        rows = [
            [number(e["time_s"], ".3f"), str(e["frame"]), _or_dash(e["context"]), e["label"]]
            for e in events
        ]
        lines += table(["time s", "frame", "context", "label"], rows)

    set_aside = summary["set_aside"]
    if set_aside:
        lines += ["", f"set aside, not markers ({len(set_aside)})"]
        lines += table(["label", "reason"], [[p["label"], p["reason"]] for p in set_aside])

    if summary["warnings"]:
        lines += ["", f"warnings ({len(summary['warnings'])})"]
        lines += [f"  - {w}" for w in summary["warnings"]]
    return lines
