"""``c3dsim compare REF.c3d CAND.c3d``: how similar are the two recorded movements."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from cli.common import BadInput, number, options_argument, print_json, table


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
    # Imported on use: the reader and the indicators are the slow imports, and
    # --help or synth need neither.
    from cli.reading import read_recording
    from services.analysis.pipeline import analyse
    from services.errors import InvalidOptions
    from services.indicators import NothingToCompare
    from services.options import parse_options

    try:
        options = parse_options(options_argument(args.options))
    except InvalidOptions as exc:
        named = "; ".join(f"{e.field}: {e.message}" for e in exc.errors)
        raise BadInput(f"invalid options: {named}") from exc
    reference = read_recording(args.reference)
    candidate = read_recording(args.candidate)
    try:
        result = analyse(reference, candidate, options)
    except NothingToCompare as exc:
        raise BadInput(str(exc)) from exc
    if args.json:
        print_json(result)
    else:
        print("\n".join(render(result, reference=args.reference, candidate=args.candidate)))
    return 0


def _undefined(entry: dict[str, Any], name: str) -> str:
    reason = (entry.get("undefined") or {}).get(name)
    return f"n/a ({reason})" if reason else "n/a"


def _indicator(entry: dict[str, Any], name: str, spec: str, unit: str = "") -> str:
    value = entry.get(name)
    if value is None:
        return _undefined(entry, name)
    return number(value, spec) + unit


def render(result: dict[str, Any], *, reference: Path, candidate: Path) -> list[str]:
    """The human-readable report of ``ComparisonResult.to_dict()``."""
    pooled = dict(result["indicators"], undefined=result.get("undefined"))
    lines = []
    for role, path in (("reference", reference), ("candidate", candidate)):
        info = result.get(role) or {}
        lines.append(
            f"{role:<10} {path}: {info.get('frames', '?')} frames at "
            f"{number(info.get('rate_hz'), 'g')} Hz, {info.get('markers', '?')} markers"
        )
    lines += [
        f"compared   {result['frames_compared']} frames x {result['markers_compared']} markers, "
        f"coverage {number(result['coverage'] * 100.0, '.1f')}%",
        "",
        f"pearson r  {_indicator(pooled, 'pearson', '.6f')}",
        f"MSE        {_indicator(pooled, 'mse', '.6g', ' mm^2')}",
        f"RMSE       {_indicator(pooled, 'rmse', '.6g', ' mm')}",
    ]
    lines += _more_indicators(pooled)
    lines += _alignment(result)
    if result.get("anticorrelated"):
        lines.append("the movements are anticorrelated (r < 0): mirrored or reversed?")
    per_axis = result.get("per_axis") or {}
    if per_axis:
        lines.append("per axis")
        undefined = result.get("undefined") or {}
        rows = []
        for axis, values in per_axis.items():
            entry = _axis_entry(values, axis, undefined)
            rows.append(
                [
                    axis,
                    f"r {_indicator(entry, 'pearson', '.6f')}",
                    f"MSE {_indicator(entry, 'mse', '.6g', ' mm^2')}",
                    f"RMSE {_indicator(entry, 'rmse', '.6g', ' mm')}",
                ]
            )
        lines += table(["", "", "", ""], rows)[1:]

    lines += _listing("warnings", result.get("warnings") or [])
    unmatched = result.get("unmatched") or {}
    for role in ("reference", "candidate"):
        labels = unmatched.get(role) or []
        if labels:
            lines += ["", f"only in the {role} ({len(labels)}): {', '.join(labels)}"]
    set_aside = result.get("set_aside") or {}
    for role in ("reference", "candidate"):
        points = set_aside.get(role) or []
        if points:
            described = ", ".join(f"{p['label']} ({p['reason']})" for p in points)
            lines += ["", f"set aside in the {role} ({len(points)}): {described}"]

    markers = result.get("per_marker") or []
    if markers:
        rows = [
            [
                m["label"],
                number(m.get("pearson"), ".6f"),
                number(m.get("mse"), ".6g"),
                number(m.get("rmse"), ".6g"),
                str(m.get("frames", "")),
                _reasons(m),
            ]
            for m in markers
        ]
        lines += ["", "per marker"]
        lines += table(["label", "r", "MSE mm^2", "RMSE mm", "frames", "n/a because"], rows)
    return lines


_SHOWN = ("pearson", "mse", "rmse")


def _more_indicators(pooled: dict[str, Any]) -> list[str]:
    if "mae" not in pooled:
        return []
    fit = pooled.get("linear_fit") or {}
    return [
        f"MAE        {_indicator(pooled, 'mae', '.6g', ' mm')}",
        f"RMSE %ROM  {_indicator(pooled, 'rmse_pct_rom', '.4g', ' %')}",
        f"CMC        {_indicator(pooled, 'cmc', '.6f')}",
        f"linear fit a1 {number(fit.get('a1'), '.4f')}, a0 {number(fit.get('a0'), '.4g')} mm, "
        f"R^2 {number(fit.get('r2'), '.4f')}",
    ]


def _alignment(result: dict[str, Any]) -> list[str]:
    lines: list[str] = []
    time = (result.get("alignment") or {}).get("time") or {}
    if time.get("mode") == "lag":
        lines.append(
            f"lag        {time['lag_frames']} frames ({number(time.get('lag_s'), '.4g')} s): "
            "candidate frame i + lag matches reference frame i"
        )
    elif time.get("mode") == "dtw":
        lines.append(
            f"DTW        distance {number(time.get('distance_mm'), '.6g')} mm, "
            f"normalised {number(time.get('normalised_distance_mm'), '.6g')} mm"
        )
    mirror = result.get("mirror") or {}
    if mirror.get("suspected"):
        lines.append(
            f"mirror     the candidate fits better with its {mirror['best_axis']} reflected"
        )
    cycles = result.get("cycles")
    if cycles:
        summary = cycles["summary"]["pearson"]
        lines.append(
            f"cycles     reference {cycles['reference']['count']}, candidate "
            f"{cycles['candidate']['count']} ({cycles['pairing']} pairing); per-cycle r "
            f"mean {number(summary['mean'], '.4f')}, sd {number(summary['sd'], '.4f')}; "
            f"most similar #{cycles['most_similar']}, least #{cycles['least_similar']}"
        )
    return lines


def _axis_entry(values: dict[str, Any], axis: str, undefined: dict[str, str]) -> dict[str, Any]:
    # Reasons for undefined pooled per-axis values sit in the result's
    # top-level ``undefined`` map, keyed "per_axis.<axis>.<indicator>".
    reasons = {
        n: undefined[f"per_axis.{axis}.{n}"] for n in _SHOWN if f"per_axis.{axis}.{n}" in undefined
    }
    return dict(values, undefined=reasons)


def _reasons(marker: dict[str, Any]) -> str:
    # Last column, so one long reason does not widen every row; only for the
    # columns shown (``undefined`` also explains the per-axis values).
    undefined = marker.get("undefined") or {}
    return "; ".join(f"{name}: {undefined[name]}" for name in _SHOWN if name in undefined)


def _listing(title: str, items: list[str]) -> list[str]:
    if not items:
        return []
    return ["", f"{title} ({len(items)})", *(f"  - {item}" for item in items)]
