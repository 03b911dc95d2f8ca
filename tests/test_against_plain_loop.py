"""The indicators equal a deliberately plain loop over the README's formulas, on real pairs."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest

from services.c3d import read_c3d
from services.c3d.recording import Recording
from services.indicators import compare
from tests.conftest import CORPUS

# Every test here, on each engine of the kernel (tests/conftest.py).
pytestmark = pytest.mark.usefixtures("each_kernel_engine")


def _pairs(corpus_dir: Path) -> list[tuple[str, str]]:
    with open(corpus_dir / "PAIRS.tsv", newline="") as f:
        rows = list(csv.DictReader(f, delimiter="\t"))
    return [(r["file_a"], r["file_b"]) for r in rows if r["file_b"] != "(same file)"]


def plain_indicators(x: Recording, y: Recording) -> dict[str, float]:
    """MSE and pooled r, one sample at a time, exactly as the README states them."""
    pairs = [(i, y.match_keys.index(k)) for i, k in enumerate(x.match_keys) if k in y.match_keys]
    n = min(x.frames, y.frames)
    X, Y = x.positions_mm.tolist(), y.positions_mm.tolist()

    def counted(f: int, i: int, j: int) -> bool:
        return all(math.isfinite(v) for v in X[f][i] + Y[f][j])

    squares, samples = 0.0, 0
    mean_x = {}
    mean_y = {}
    for i, j in pairs:
        frames = [f for f in range(n) if counted(f, i, j)]
        for f in frames:
            samples += 1
            for a in range(3):
                squares += (X[f][i][a] - Y[f][j][a]) ** 2
        for a in range(3):
            if frames:
                mean_x[i, a] = sum(X[f][i][a] for f in frames) / len(frames)
                mean_y[i, a] = sum(Y[f][j][a] for f in frames) / len(frames)
    sxy = sxx = syy = 0.0
    for i, j in pairs:
        for f in range(n):
            if counted(f, i, j):
                for a in range(3):
                    dx = X[f][i][a] - mean_x[i, a]
                    dy = Y[f][j][a] - mean_y[i, a]
                    sxy += dx * dy
                    sxx += dx * dx
                    syy += dy * dy
    return {
        "mse": squares / (3 * samples),
        "pearson": sxy / math.sqrt(sxx * syy),
        "samples": samples,
        "markers": len(pairs),
    }


@pytest.mark.parametrize(("file_a", "file_b"), _pairs(CORPUS))
def test_indicators_equal_the_plain_loop(corpus: Path, file_a: str, file_b: str) -> None:
    x, y = read_c3d(corpus / file_a), read_c3d(corpus / file_b)
    expected = plain_indicators(x, y)
    assert expected["markers"] > 0, "every listed pair shares labels once prefixes are stripped"
    result = compare(x, y).to_dict()
    assert result["markers_compared"] == expected["markers"]
    n = min(x.frames, y.frames)
    assert result["coverage"] == pytest.approx(
        expected["samples"] / (n * expected["markers"]), rel=1e-12
    )
    for name in ("mse", "pearson"):
        value = expected[name]
        assert result["indicators"][name] == pytest.approx(value, rel=1e-9, abs=1e-12), name
