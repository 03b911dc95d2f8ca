"""The ``c3dsim`` command on files it synthesised itself, in-process and as a real process."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import ezc3d
import numpy as np
import pytest

from cli import main
from services.c3d.write import write_c3d

REPO = Path(__file__).resolve().parents[1]
FRAMES = 2143  # 10 strokes at 28 strokes/min, 100 Hz
PERTURBED = ["--perturb", "shift:HANDLE:10,-5,3", "--perturb", "late-arms:0.2"]


def _synth(path: Path, *options: str) -> Path:
    assert main(["synth", str(path), "--noise", "0.5", "--seed", "3", *options]) == 0
    return path


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("cli")
    text = folder / "notes.c3d"
    text.write_text("these are my notes, not a motion capture\n")
    # A real C3D file sharing no marker with the rower.
    disjoint = folder / "walking.c3d"
    write_c3d(disjoint, np.ones((FRAMES, 2, 3)), ["LHEE", "RHEE"], 100.0)
    return {
        "reference": _synth(folder / "reference.c3d"),
        "perturbed": _synth(folder / "perturbed.c3d", *PERTURBED),
        "gappy": _synth(folder / "gappy.c3d", "--gaps", "0.05"),
        "text": text,
        "missing": folder / "nowhere.c3d",
        "disjoint": disjoint,
    }


def _points(path: Path) -> np.ndarray:
    """The file's trajectories as ezc3d reads them, ``(frames, markers, 3)``."""
    return np.transpose(ezc3d.c3d(str(path))["data"]["points"][:3], (2, 1, 0))


def _json(capsys: pytest.CaptureFixture[str], argv: list[str]) -> dict[str, Any]:
    assert main(argv) == 0
    result: dict[str, Any] = json.loads(capsys.readouterr().out)
    return result


def test_synth_reports_what_it_wrote(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "rowing.c3d"
    assert main(["synth", str(path), "--strokes", "3", "--rate", "50"]) == 0
    assert "3 Catch events" in capsys.readouterr().out
    assert _points(path).shape[1] == 14


def test_a_recording_compared_with_itself_is_identical(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    result = _json(capsys, ["compare", str(files["reference"]), str(files["reference"]), "--json"])
    assert result["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-12)
    assert result["indicators"]["mse"] == 0.0
    assert result["indicators"]["rmse"] == 0.0
    assert result["frames_compared"] == FRAMES
    assert result["markers_compared"] == 14
    assert result["coverage"] == pytest.approx(1.0)
    assert result["anticorrelated"] is False


def test_mse_against_a_perturbed_recording_is_the_mean_squared_difference(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    result = _json(capsys, ["compare", str(files["reference"]), str(files["perturbed"]), "--json"])
    # Same seed, so the noise is the same in both: the difference is the perturbation.
    squared = (_points(files["reference"]) - _points(files["perturbed"])) ** 2
    assert result["indicators"]["mse"] == pytest.approx(squared.mean(), rel=1e-9)
    assert result["indicators"]["rmse"] == pytest.approx(np.sqrt(squared.mean()), rel=1e-9)
    per_marker = {m["label"]: m for m in result["per_marker"]}
    handle = list(ezc3d.c3d(str(files["reference"]))["parameters"]["POINT"]["LABELS"]["value"])
    assert per_marker["HANDLE"]["mse"] == pytest.approx(
        squared[:, handle.index("HANDLE")].mean(), rel=1e-9
    )
    assert 0.0 < result["indicators"]["pearson"] < 1.0


def test_readable_compare_shows_units_and_a_row_per_marker(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["compare", str(files["reference"]), str(files["perturbed"])]) == 0
    out = capsys.readouterr().out
    assert "mm^2" in out
    assert "RMSE" in out
    assert f"{FRAMES} frames x 14 markers" in out
    rows = [line.split()[0] for line in out.splitlines() if line.startswith("  ")]
    assert {"HANDLE", "LWRI", "RANK", "SEAT"} <= set(rows)


def test_an_undefined_indicator_reads_n_a_with_its_reason() -> None:
    from cli.compare import render
    from services.results.legacy import read_result

    axis = {"pearson": None, "mse": 0.0, "rmse": 0.0}
    result = {
        "indicators": {"pearson": None, "mse": 0.0, "rmse": 0.0},
        "frames_compared": 10,
        "markers_compared": 1,
        "coverage": 1.0,
        "per_axis": {"x": axis, "y": axis, "z": axis},
        "per_marker": [
            {
                "label": "LANK",
                "pearson": None,
                "mse": 0.0,
                "rmse": 0.0,
                "frames": 10,
                "undefined": {"pearson": "the marker does not move"},
            }
        ],
        "warnings": [],
        "reference": {"frames": 10, "rate_hz": 100.0, "markers": 1},
        "candidate": {"frames": 10, "rate_hz": 100.0, "markers": 1},
    }
    # A result as schema 1 stored it, read through the typed reader: prose becomes its code.
    lines = render(read_result(result), reference=Path("a.c3d"), candidate=Path("b.c3d"))
    assert any(line.startswith("pearson r  n/a") for line in lines)
    ankle = next(line for line in lines if line.strip().startswith("LANK"))
    assert ankle.split()[1] == "n/a"
    assert ankle.endswith("pearson: both_still (neither recording moves there (zero variance))")


def test_inspect_json_is_the_recording_summary_with_gap_runs(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    summary = _json(capsys, ["inspect", str(files["gappy"]), "--json"])
    assert summary["frames"] == FRAMES
    assert summary["rate_hz"] == 100.0
    assert summary["units"] == "mm"
    assert summary["first_frame"] == 1
    assert [e["label"] for e in summary["events"]] == ["Catch"] * 10
    missing = np.isnan(_points(files["gappy"])).any(axis=2)
    for column, marker in enumerate(summary["markers"]):
        assert marker["missing_frames"] == missing[:, column].sum()
        assert 1 <= marker["gap_runs"] <= marker["missing_frames"]
        assert marker["longest_gap_frames"] <= marker["missing_frames"]
    assert summary["info"]["subjects"] == ["synthetic rower"]


def test_readable_inspect_lists_markers_and_events(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["inspect", str(files["gappy"])]) == 0
    out = capsys.readouterr().out
    assert f"{FRAMES} from frame 1, 100 Hz" in out
    assert "markers (14)" in out
    assert "events (10)" in out
    assert "Catch" in out


@pytest.mark.parametrize("bad", ["text", "missing"])
@pytest.mark.parametrize("command", ["compare", "inspect"])
def test_bad_input_is_one_line_on_stderr_and_exit_code_1(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str], bad: str, command: str
) -> None:
    argv = [command, str(files["reference"]), str(files[bad])]
    if command == "inspect":
        argv = [command, str(files[bad])]
    assert main(argv) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("c3dsim: error: ")
    assert str(files[bad]) in lines[0]


def test_recordings_without_a_common_marker_are_bad_input(
    files: dict[str, Path], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["compare", str(files["reference"]), str(files["disjoint"])]) == 1
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == 1
    assert lines[0].startswith("c3dsim: error: ")


@pytest.mark.parametrize(
    "argv",
    [
        ["compare", "only-one.c3d"],
        ["frobnicate"],
        ["synth", "out.c3d", "--perturb", "wobble:1"],
        ["synth", "out.c3d", "--gaps", "1.5"],
    ],
)
def test_bad_usage_exits_with_2(argv: list[str], capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert "Traceback" not in capsys.readouterr().err


def _c3dsim(*argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "cli", *argv],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )


def test_as_a_process_compare_prints_json(files: dict[str, Path]) -> None:
    done = _c3dsim("compare", str(files["reference"]), str(files["reference"]), "--json")
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)["indicators"]["mse"] == 0.0


def test_as_a_process_bad_input_has_no_traceback(files: dict[str, Path]) -> None:
    done = _c3dsim("compare", str(files["reference"]), str(files["text"]))
    assert done.returncode == 1
    assert "Traceback" not in done.stderr
    assert len(done.stderr.splitlines()) == 1
    assert done.stderr.startswith("c3dsim: error: ")


def test_the_installed_console_script_runs() -> None:
    script = Path(sys.executable).parent / "c3dsim"
    if not script.exists():
        pytest.skip(f"the console script is not installed beside {sys.executable}")
    done = subprocess.run(
        [str(script), "--help"], capture_output=True, text=True, timeout=60, check=False
    )
    assert done.returncode == 0
    assert "compare" in done.stdout


def test_summary_gives_the_reason_for_an_undefined_per_axis_r(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # Without noise the synthetic rower moves in the sagittal (x, z) plane only.
    flat = tmp_path / "flat.c3d"
    assert main(["synth", str(flat), "--strokes", "2"]) == 0
    capsys.readouterr()
    assert main(["compare", str(flat), str(flat)]) == 0
    y_row = next(line for line in capsys.readouterr().out.splitlines() if line.startswith("  y "))
    assert "r n/a (both_still: neither recording moves there (zero variance))" in y_row


def test_readable_compare_with_rowing_prints_each_recordings_strokes(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    slow = _synth(tmp_path / "slow.c3d", "--stroke-rate", "22")
    fast = _synth(tmp_path / "fast.c3d", "--stroke-rate", "30", "--drive-fraction", "0.45")
    assert main(["compare", str(slow), str(fast), "--options", '{"rowing": {}}']) == 0
    out = capsys.readouterr().out
    lines = {line.split()[1]: line for line in out.splitlines() if line.startswith("rowing ")}
    assert set(lines) == {"reference", "candidate"}
    # The printed rates are the synthesised ones, to the 0.3 spm the rowing tests allow.
    for role, spm in (("reference", 22.0), ("candidate", 30.0)):
        printed = float(lines[role].split(" strokes at ")[1].split()[0])
        assert abs(printed - spm) <= 0.3, lines[role]
    ratio = float(lines["candidate"].split("drive:recovery ")[1].split(";")[0])
    assert abs(ratio - 0.45 / 0.55) <= 0.03


def test_readable_compare_with_spm_names_the_markers_and_spans_the_json_has(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    reference = _synth(tmp_path / "steady.c3d", "--variability", "0.03")
    late = _synth(tmp_path / "late.c3d", "--variability", "0.03", "--perturb", "late-arms:0.3")
    capsys.readouterr()  # what synth printed
    options = json.dumps(
        {"cycles": {"mode": "marker", "marker": "HANDLE", "axis": "-x"}, "spm": {"alpha": 0.05}}
    )
    argv = ["compare", str(reference), str(late), "--options", options]
    result = _json(capsys, [*argv, "--json"])
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    (spm_line,) = [line for line in out if line.startswith("SPM ")]
    differing = {m["label"]: m["clusters"] for m in result["spm"]["markers"] if m.get("clusters")}
    assert {"HANDLE", "LWRI", "RWRI"} <= set(differing)
    tested = sum("reason" not in m for m in result["spm"]["markers"])
    assert f"{len(differing)} of {tested} tested markers differ" in spm_line
    for label, clusters in differing.items():
        spans = ", ".join(f"{c['start_pct']:.1f}-{c['end_pct']:.1f} %" for c in clusters)
        assert f"{label} {spans}" in spm_line
    (difference_line,) = [line for line in out if line.startswith("difference ")]
    timing = result["difference"]["pooled"]["timing"]
    assert f"timing {timing:+.2f} % of the cycle" in difference_line


def test_readable_compare_ranks_cycles_only_when_there_are_two(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # 2 strokes: one cycle from catch to catch; 3 strokes: two cycles.
    for strokes, cycles in (("2", 1), ("3", 2)):
        recording = _synth(tmp_path / f"rower{strokes}.c3d", "--strokes", strokes)
        capsys.readouterr()  # what synth printed
        argv = [
            "compare",
            str(recording),
            str(recording),
            "--options",
            '{"cycles": {"mode": "auto"}}',
        ]
        result = _json(capsys, [*argv, "--json"])
        assert len(result["cycles"]["per_cycle"]) == cycles
        assert main(argv) == 0
        (line,) = [x for x in capsys.readouterr().out.splitlines() if x.startswith("cycles ")]
        ranked = f"most similar #{result['cycles']['most_similar']}, "
        assert (ranked in line) is (cycles > 1), line
