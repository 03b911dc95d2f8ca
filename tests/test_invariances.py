"""The same movement stored differently must compare as the same movement."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from services.c3d import read_c3d
from services.c3d.write import write_c3d
from services.indicators import compare

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")

SAMPLE01 = "kineticstoolkit/data/c3d_test_suite/Sample01"


@pytest.mark.parametrize("variant", ["Eb015pr", "Eb015vi", "Eb015vr"])
def test_same_trial_in_other_processor_and_storage_formats(corpus: Path, variant: str) -> None:
    # PC-integer against PC-real, DEC-integer and DEC-real copies of one trial.
    reference = read_c3d(corpus / SAMPLE01 / "Eb015pi.c3d")
    candidate = read_c3d(corpus / SAMPLE01 / f"{variant}.c3d")
    assert (reference.info.processor, reference.info.storage) == ("intel", "integer")
    assert (candidate.info.processor, candidate.info.storage) == {
        "Eb015pr": ("intel", "float"),
        "Eb015vi": ("dec", "integer"),
        "Eb015vr": ("dec", "float"),
    }[variant]
    result = compare(reference, candidate).to_dict()
    assert result["markers_compared"] == 26
    assert result["frames_compared"] == 450
    assert result["indicators"]["mse"] < 0.01
    assert result["indicators"]["pearson"] > 0.99999


def test_a_file_rewritten_in_metres_compares_equal(corpus: Path, tmp_path: Path) -> None:
    original = read_c3d(corpus / SAMPLE01 / "Eb015pr.c3d")
    path = tmp_path / "metres.c3d"
    write_c3d(path, original.positions_mm, original.labels, original.rate_hz, units="m")
    metres = read_c3d(path)
    assert metres.units == "m"
    finite = np.isfinite(metres.positions_mm)
    # The file really holds metres: stored values are 1000 times smaller.
    assert np.nanmax(np.abs(metres.positions_mm)) > 100.0
    result = compare(original, metres).to_dict()
    assert finite.sum() == np.isfinite(original.positions_mm).sum()
    assert result["coverage"] == pytest.approx(compare(original, original).to_dict()["coverage"])
    # float32 metres keep about 1e-4 mm of a 1 m coordinate.
    assert result["indicators"]["mse"] < 1e-6
    assert result["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-9)


def test_markers_in_another_order_compare_equal(corpus: Path, tmp_path: Path) -> None:
    original = read_c3d(corpus / SAMPLE01 / "Eb015pr.c3d")
    order = np.random.default_rng(7).permutation(original.markers)
    path = tmp_path / "shuffled.c3d"
    write_c3d(
        path, original.positions_mm[:, order], [original.labels[i] for i in order], original.rate_hz
    )
    shuffled = read_c3d(path)
    assert shuffled.labels != original.labels
    result = compare(original, shuffled).to_dict()
    assert result["markers_compared"] == original.markers
    assert result["indicators"]["mse"] == 0.0
    assert result["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-12)
    # The breakdown follows the reference's order, whatever the candidate's.
    assert [m["label"] for m in result["per_marker"]] == list(original.labels)
