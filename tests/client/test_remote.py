"""``c3dsim submit|wait|results`` on a real comparison, the output read back."""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest

from cli import main
from cli.remote import CSV_COLUMNS
from client import C3DSimClient, Recording
from services.c3d.write import write_c3d
from tests.client.conftest import CANDIDATE, REFERENCE
from tests.e2e.stack import Stack


@pytest.fixture
def service(stack: Stack, api_key: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The service named the way a lab's shell would: in the environment."""
    monkeypatch.setenv("C3DSIM_URL", stack.url)
    monkeypatch.setenv("C3DSIM_API_KEY", api_key)


def run(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


@pytest.fixture(scope="module")
def recordings(client: C3DSimClient) -> dict[str, Recording]:
    """The sample trial, stored twice (two of its c3d.org format variants)."""
    return {
        "reference": client.upload_recording(REFERENCE),
        "candidate": client.upload_recording(CANDIDATE),
    }


def test_submit_wait_and_results_in_every_format(
    service: None, client: C3DSimClient, recordings: dict[str, Recording],
    capsys: pytest.CaptureFixture[str],
) -> None:  # fmt: skip
    reference, candidate = recordings["reference"], recordings["candidate"]
    code, out, _ = run(capsys, "submit", str(reference.id), str(candidate.id), "--options", "{}")
    assert code == 0
    comparison_id = out.strip()
    code, out, err = run(capsys, "wait", comparison_id, "--timeout-s", "120")
    assert code == 0, err
    assert out.startswith(f"comparison {comparison_id}: succeeded, pearson r ")
    assert f"comparison {comparison_id}: " in err  # a status line (stderr is no terminal)

    api_result = client.get_comparison(comparison_id).result
    assert api_result is not None
    code, out, _ = run(capsys, "results", comparison_id, "--format", "json")
    assert code == 0 and json.loads(out) == api_result

    code, out, _ = run(capsys, "results", comparison_id, "--format", "csv")
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(out)))
    assert tuple(rows[0].keys()) == CSV_COLUMNS
    markers = api_result["per_marker"]
    assert [row["label"] for row in rows] == [m["label"] for m in markers]
    for row, marker in zip(rows, markers, strict=True):
        expected = {
            "pearson": marker["pearson"], "mse": marker["mse"], "rmse": marker["rmse"],
            "frames": marker["frames"],
            **{f"{name}_{axis}": marker["per_axis"][name][a]
               for a, axis in enumerate("xyz") for name in ("pearson", "mse")},
        }  # fmt: skip
        for column, value in expected.items():
            if value is None:
                assert row[column] == "", (column, row)
            else:
                assert float(row[column]) == value, (column, row)  # exact: repr round-trips

    code, out, _ = run(capsys, "results", comparison_id)
    assert code == 0
    lines = out.splitlines()
    assert lines[0].startswith(f"comparison {comparison_id}: succeeded")
    pooled = api_result["indicators"]["pearson"]
    assert any(line.startswith("pearson r") and f"{pooled:.6f}" in line for line in lines)
    assert any(str(reference.id) in line for line in lines)
    table = lines[lines.index("per marker") + 1 :]
    assert table[0].split()[:5] == ["label", "r", "MSE", "mm^2", "RMSE"]
    assert [line.split()[0] for line in table[1:]] == [m["label"] for m in markers]


def test_a_failed_comparison_exits_1_with_its_reason(
    service: None, client: C3DSimClient, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # A real C3D file sharing no marker with the reference: nothing to compare.
    disjoint = tmp_path / "disjoint.c3d"
    write_c3d(disjoint, np.ones((50, 2, 3)), ["NOTHING1", "NOTHING2"], 100.0)
    other = client.upload_recording(disjoint)
    reference = client.upload_recording(REFERENCE)
    code, out, _ = run(capsys, "submit", str(reference.id), str(other.id))
    assert code == 0
    comparison_id = out.strip()
    code, out, err = run(capsys, "wait", comparison_id, "--timeout-s", "120")
    assert code == 1
    assert f"comparison {comparison_id} failed: " in err
    code, _, err = run(capsys, "results", comparison_id, "--format", "csv")
    assert code == 1 and err.startswith("c3dsim: error: ") and "failed" in err


def test_usage_errors_are_caught_before_any_request(
    capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("C3DSIM_URL", raising=False)
    monkeypatch.delenv("C3DSIM_API_KEY", raising=False)
    code, _, err = run(capsys, "results", "some-id")
    assert code == 2 and "C3DSIM_URL" in err
    code, _, err = run(capsys, "submit", "a", "b", "--options", "[1]", "--url", "http://x")
    assert code == 1 and "JSON object" in err


def test_an_unknown_comparison_is_the_services_404(
    service: None, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(capsys, "results", "00000000-0000-0000-0000-000000000000")
    assert code == 1 and "404" in err and err.count("\n") == 1


def test_an_undefined_value_is_an_empty_csv_cell() -> None:
    from cli.remote import csv_rows

    # A schema-1 result (per-axis objects), read through the typed reader.
    rows = csv_rows(
        {"per_marker": [{"label": "LASI", "pearson": None, "mse": 0.1, "rmse": math.sqrt(0.1),
                         "frames": 3, "per_axis": {"x": {"pearson": None, "mse": 0.2}}}]}
    )  # fmt: skip
    assert rows == [["LASI", "", "0.1", repr(math.sqrt(0.1)), "3", "", "0.2", "", "", "", ""]]
