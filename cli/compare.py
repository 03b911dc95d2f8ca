"""``c3dsim compare REF.c3d CAND.c3d``: how similar are the two recorded movements."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from cli.common import BadInput, number, options_argument, table

if TYPE_CHECKING:  # the model imports pydantic: not for --help
    from services.results.model import ComparisonResult, Reason

AXES = ("x", "y", "z")


def add_parser(commands: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    parser = commands.add_parser(
        "compare",
        help="compare two recordings (Pearson r, MSE, RMSE)",
        description="Compare the marker trajectories of two C3D files, frame by frame, "
        "over the markers they share.",
    )
    parser.add_argument("reference", type=Path, metavar="REF.c3d")
    parser.add_argument("candidate", type=Path, metavar="CAND.c3d")
    parser.add_argument("--json", action="store_true", help="print the full result as JSON")
    parser.add_argument(
        "--options",
        metavar="JSON",
        help="the comparison's options as JSON, or @FILE to read them from a file "
        "(the API's schema; default: the paper's frame-by-frame comparison)",
    )
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from concurrent.futures import ThreadPoolExecutor

    from cli.reading import read_recording

    # The files are read (in the reader's own process, see services.c3d.sandbox)
    # while this process imports the analysis: on two cores the two overlap
    # instead of adding up. One comparison runs on the kernel's numpy engine
    # (services.indicators.kernel), the same bits as the compiled one without
    # the second numba takes to import and load.
    with ThreadPoolExecutor(max_workers=1, thread_name_prefix="read") as pool:
        reading = pool.submit(
            lambda: [read_recording(args.reference), read_recording(args.candidate)]
        )
        # Imported on use: the analysis is the slow import, and --help or synth need none of it.
        from services.analysis.pipeline import analyse
        from services.errors import InvalidOptions
        from services.indicators import NothingToCompare
        from services.options import parse_options

        try:
            options = parse_options(options_argument(args.options))
        except InvalidOptions as exc:
            named = "; ".join(f"{e.field}: {e.message}" for e in exc.errors)
            raise BadInput(f"invalid options: {named}") from exc
        reference, candidate = reading.result()
    try:
        result = analyse(reference, candidate, options)
    except NothingToCompare as exc:
        raise BadInput(str(exc)) from exc
    if args.json:
        # Byte for byte the result the API stores and serves for these files and options.
        sys.stdout.write(result.to_json().decode() + "\n")
    else:
        print("\n".join(render(result, reference=args.reference, candidate=args.candidate)))
    return 0


def _value(value: float | None, reason: Reason | None, spec: str, unit: str = "") -> str:
    if value is None:
        return f"n/a ({reason.value}: {reason.text})" if reason else "n/a"
    return number(value, spec) + unit


def render(result: ComparisonResult, *, reference: Path, candidate: Path) -> list[str]:
    """The human-readable report of a result (reasons for n/a as the README's codes)."""
    pooled, undefined = result.indicators, result.undefined
    lines = []
    for role, path in (("reference", reference), ("candidate", candidate)):
        info = result.reference if role == "reference" else result.candidate
        lines.append(
            f"{role:<10} {path}: {info.frames if info.frames is not None else '?'} frames at "
            f"{number(info.rate_hz, 'g')} Hz, "
            f"{info.markers if info.markers is not None else '?'} markers"
        )
    lines += [
        f"compared   {result.frames_compared} frames x {result.markers_compared} markers, "
        f"coverage {number(result.coverage * 100.0, '.1f')}%",
        "",
        f"pearson r  {_value(pooled.pearson, undefined.get('pearson'), '.6f')}",
        f"MSE        {_value(pooled.mse, undefined.get('mse'), '.6g', ' mm^2')}",
        f"RMSE       {_value(pooled.rmse, undefined.get('rmse'), '.6g', ' mm')}",
        f"MAE        {_value(pooled.mae, undefined.get('mae'), '.6g', ' mm')}",
        f"RMSE %ROM  {_value(pooled.rmse_pct_rom, undefined.get('rmse_pct_rom'), '.4g', ' %')}",
        f"CMC        {_value(pooled.cmc, undefined.get('cmc'), '.6f')}",
        f"linear fit a1 {number(pooled.linear_fit.a1, '.4f')}, "
        f"a0 {number(pooled.linear_fit.a0, '.4g')} mm, R^2 {number(pooled.linear_fit.r2, '.4f')}",
    ]
    lines += _alignment(result)
    lines += _issue_13(result)
    lines += _differences(result)
    if result.anticorrelated:
        lines.append("the movements are anticorrelated (r < 0): mirrored or reversed?")
    lines.append("per axis")
    rows = []
    for axis in AXES:
        values = result.per_axis.axis(axis)
        rows.append(
            [
                axis,
                f"r {_value(values.pearson, undefined.get(f'per_axis.{axis}.pearson'), '.6f')}",
                f"MSE {_value(values.mse, undefined.get(f'per_axis.{axis}.mse'), '.6g', ' mm^2')}",
                f"RMSE {_value(values.rmse, undefined.get(f'per_axis.{axis}.rmse'), '.6g', ' mm')}",
            ]
        )
    lines += table(["", "", "", ""], rows)[1:]

    lines += _listing("warnings", result.warnings)
    for role in ("reference", "candidate"):
        labels = getattr(result.unmatched, role)
        if labels:
            lines += ["", f"only in the {role} ({len(labels)}): {', '.join(labels)}"]
    for role in ("reference", "candidate"):
        grouped: dict[str, list[str]] = getattr(result.set_aside, role)
        count = sum(len(labels) for labels in grouped.values())
        if count:
            described = "; ".join(f"{why}: {', '.join(labels)}" for why, labels in grouped.items())
            lines += ["", f"set aside in the {role} ({count}): {described}"]

    if result.per_marker:
        marker_rows = [
            [
                m.label,
                number(m.pearson, ".6f"),
                number(m.mse, ".6g"),
                number(m.rmse, ".6g"),
                str(m.frames),
                _reasons(m.undefined),
            ]
            for m in result.per_marker
        ]
        lines += ["", "per marker"]
        lines += table(["label", "r", "MSE mm^2", "RMSE mm", "frames", "n/a because"], marker_rows)
    return lines


_SHOWN = ("pearson", "mse", "rmse")


def _alignment(result: ComparisonResult) -> list[str]:
    from services.results.model import DtwAlignment, LagAlignment

    lines: list[str] = []
    time = result.alignment.time
    if isinstance(time, LagAlignment):
        lines.append(
            f"lag        {time.lag_frames} frames ({number(time.lag_s, '.4g')} s): "
            "candidate frame i + lag matches reference frame i"
        )
    elif isinstance(time, DtwAlignment):
        lines.append(
            f"DTW        distance {number(time.distance_mm, '.6g')} mm, "
            f"normalised {number(time.normalised_distance_mm, '.6g')} mm"
        )
    if result.mirror.suspected:
        lines.append(
            f"mirror     the candidate fits better with its {result.mirror.best_axis} reflected"
        )
    cycles = result.cycles
    if cycles:
        summary = cycles.summary.pearson
        lines.append(
            f"cycles     reference {cycles.reference.count}, candidate "
            f"{cycles.candidate.count} ({cycles.pairing} pairing); per-cycle r "
            f"mean {number(summary.mean, '.4f')}, sd {number(summary.sd, '.4f')}"
            + _ranking(cycles.most_similar, cycles.least_similar, len(cycles.per_cycle))
        )
    return lines


def _ranking(most: int | None, least: int | None, compared: int) -> str:
    # One cycle has nothing to be ranked against: "most #0, least #0" said nothing.
    if compared < 2 or most is None or least is None:
        return ""
    return f"; most similar #{most}, least #{least}"


def _issue_13(result: ComparisonResult) -> list[str]:
    """The rowing strokes, the auto-mapped pairs and the model points, when there are."""
    lines: list[str] = []
    if result.rowing is not None:
        for role in ("reference", "candidate"):
            side = getattr(result.rowing, role)
            sequence = side.sequence
            lines.append(
                f"rowing     {role} {side.strokes} strokes at "
                f"{number(side.stroke_rate_spm.mean, '.2f')} spm, drive:recovery "
                f"{number(side.drive_recovery_ratio.mean, '.3f')}; peaks legs "
                f"{number(sequence.legs_pct, '.1f')} %, trunk {number(sequence.trunk_pct, '.1f')} "
                f"%, arms {number(sequence.arms_pct, '.1f')} % of the drive"
            )
    if result.markers is not None:
        by: dict[str, int] = {}
        for pair in result.markers.pairs:
            by[pair.by] = by.get(pair.by, 0) + 1
        lines.append(
            f"auto_map   {len(result.markers.pairs)} pairs ("
            + ", ".join(f"{name} {count}" for name, count in by.items())
            + f"), {len(result.markers.ambiguous)} ambiguous left out"
        )
    if result.model_points_set_aside is not None:
        aside = result.model_points_set_aside
        if aside.reference or aside.candidate:
            lines.append(
                f"model pts  set aside: reference {aside.reference}, candidate "
                f'{aside.candidate} (markers.model_points "keep" compares them)'
            )
    return lines


def _differences(result: ComparisonResult) -> list[str]:
    """Where in the cycle (SPM clusters) and what kind of difference (the pooled decomposition)."""
    from services.results.model import MarkerHotelling, MarkerTtest, SpmAxis

    lines: list[str] = []
    if result.progression is not None and result.progression.dominates:
        lines.append(
            "progression the markers' common path dominates r (see warnings): "
            '"space": {"mode": "translation", "translation": "centroid_path"} removes it'
        )
    spm = result.spm
    if spm is not None:
        found: list[str] = []
        for marker in spm.markers:
            spans: list[str] = []
            if isinstance(marker, MarkerHotelling):
                spans = [f"{c.start_pct:.1f}-{c.end_pct:.1f} %" for c in marker.clusters]
            elif isinstance(marker, MarkerTtest):
                for axis, entry in marker.per_axis.items():
                    if isinstance(entry, SpmAxis):
                        spans += [
                            f"{axis}{'+-'[c.sign < 0]} {c.start_pct:.1f}-{c.end_pct:.1f} %"
                            for c in entry.clusters
                        ]
            if spans:
                found.append(f"{marker.label} {', '.join(spans)}")
        tested = sum(isinstance(m, MarkerHotelling | MarkerTtest) for m in spm.markers)
        lines.append(
            f"SPM        {spm.test} at alpha {spm.alpha:g}, each marker alone (no correction "
            f"across markers): {len(found)} of {tested} tested markers differ"
            + (": " + "; ".join(found) if found else "")
        )
    difference = result.difference
    if difference is not None:
        pooled = difference.pooled
        unit = "% of the cycle" if difference.timing_unit == "pct_cycle" else "s"
        offset = pooled.offset_mm
        gain = pooled.gain
        lines.append(
            "difference pooled offset "
            + ("n/a" if offset is None else " ".join(number(v, ".2f") for v in offset))
            + " mm, gain "
            + ("n/a" if gain is None else " ".join(number(v, ".3f") for v in gain))
            + f", timing {number(pooled.timing, '+.2f')} {unit}, "
            f"shape RMSE {number(pooled.shape_rmse_mm, '.3g')} mm (per marker: --json)"
        )
    return lines


def _reasons(undefined: dict[str, Reason]) -> str:
    # Last column, so one long list does not widen every row; only for the
    # columns shown (``undefined`` also explains the per-axis values).
    return "; ".join(
        f"{name}: {undefined[name].value} ({undefined[name].text})"
        for name in _SHOWN
        if name in undefined
    )


def _listing(title: str, items: list[str]) -> list[str]:
    if not items:
        return []
    return ["", f"{title} ({len(items)})", *(f"  - {item}" for item in items)]
