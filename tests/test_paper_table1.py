"""The MSE column of the paper's Table 1, reproduced from a real recording.

The paper compares a 2982-frame rowing recording with copies in which k frames
(k = 4 and 20, evenly spaced) have every coordinate of every marker shifted by
d = 5 or 100 units (increase, decrease, alternating). With every sample valid,
MSE = k * d^2 / n exactly, which is what the paper's numbers are (their last
digits differ only by their float rounding).

The authors' recording is not public; a 2982-frame stretch of a real, gap-free
recording stands in for it. The copies are built in memory in float64: written
to C3D they would be rounded to float32 and the shift would no longer be
exactly d.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from services.c3d import read_c3d
from services.c3d.recording import Recording
from services.indicators import compare

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")

FRAMES = 2982
SOURCE = "c3dio/tests/c3d_org_samples/sample_34/AlbertoINT.c3d"  # 4921 frames, 40 markers, no gaps

# Table 1, rows 4a and 4b, the MSE column (mm^2), as printed.
PAPER_MSE = {
    (4, 5.0): 0.0335345407,
    (4, 100.0): 13.4138162,
    (20, 5.0): 0.167672702,
    (20, 100.0): 67.069081137,
}


@pytest.fixture(scope="module")
def rowing_like(corpus: Path) -> Recording:
    full = read_c3d(corpus / SOURCE)
    assert full.frames >= FRAMES and np.isfinite(full.positions_mm).all()
    return dataclasses.replace(full, positions_mm=full.positions_mm[:FRAMES].copy())


def _shifted(rec: Recording, k: int, d: float, mode: str) -> Recording:
    frames = np.linspace(0, FRAMES - 1, k).round().astype(int)  # evenly spaced
    signs = {
        "increase": np.ones(k),
        "decrease": -np.ones(k),
        "alternating": np.where(np.arange(k) % 2 == 0, 1.0, -1.0),
    }[mode]
    positions = rec.positions_mm.copy()
    positions[frames] += (signs * d)[:, None, None]
    return dataclasses.replace(rec, positions_mm=positions)


@pytest.mark.parametrize("mode", ["increase", "decrease", "alternating"])
@pytest.mark.parametrize(("k", "d"), sorted(PAPER_MSE))
def test_table1_mse_column(rowing_like: Recording, k: int, d: float, mode: str) -> None:
    result = compare(rowing_like, _shifted(rowing_like, k, d, mode)).to_dict()
    expected = k * d**2 / FRAMES
    assert result["frames_compared"] == FRAMES
    assert result["coverage"] == 1.0
    assert result["indicators"]["mse"] == pytest.approx(expected, rel=1e-6)
    # The paper's printed values carry its own rounding; they agree to 1e-8 relative.
    assert result["indicators"]["mse"] == pytest.approx(PAPER_MSE[(k, d)], rel=1e-8)
    assert result["indicators"]["rmse"] == pytest.approx(np.sqrt(expected), rel=1e-6)
    assert 0.99 < result["indicators"]["pearson"] < 1.0
