"""The frame-by-frame result written from its document is the model's JSON, byte for byte.

The worker stores ``Analysis.to_json()``, which for the default (frame by frame)
path writes the pipeline's document without validating it into the model
(``services.results.document``). These tests hold it to what the model itself
writes, ``ComparisonResult.model_validate(document).to_json()``, on the corpus's
real pairs and on generated recordings with every kind of undefined value.
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.analysis import pipeline
from services.c3d import read_c3d
from services.c3d.recording import Recording, SetAsidePoint
from services.indicators import NothingToCompare
from services.options import parse_options
from services.results.document import document_json
from services.results.model import ComparisonResult
from tests.analysis.test_measures import recording
from tests.conftest import CORPUS

# Options that keep the comparison frame by frame (``pipeline.is_paper``).
PAPER_OPTIONS: list[dict[str, Any] | None] = [
    None,
    {"markers": {"model_points": "keep"}},
    {"preprocess": {"resample": False}},
    {"schema_version": 1, "method": "frame_by_frame"},
]


def _corpus_pairs() -> Iterator[tuple[Path, Path]]:
    with open(CORPUS / "PAIRS.tsv", newline="") as f:
        for row in csv.DictReader(f, delimiter="\t"):
            a, b = CORPUS / row["file_a"], CORPUS / row["file_b"]
            if a.is_file() and b.is_file():
                yield a, b


def _model_json(analysed: pipeline.Analysis) -> bytes:
    # Through a fresh validation of the same document, not the analysis' cache.
    return ComparisonResult.model_validate(analysed.result.to_dict()).to_json()


def _fast(reference: Recording, candidate: Recording, raw: dict[str, Any] | None) -> bytes:
    """What the worker stores, the model forbidden meanwhile."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(ComparisonResult, "model_validate", _refuse)
        analysed = pipeline.analyse_with_curves(reference, candidate, parse_options(raw))
        stored = analysed.to_json()
        headline = analysed.headline()
    assert headline == ComparisonResult.model_validate_json(stored).headline()
    return stored


def _refuse(*_: Any, **__: Any) -> ComparisonResult:
    raise AssertionError("the result's model was built")


def test_the_corpus_pairs_give_the_models_bytes() -> None:
    pairs = list(_corpus_pairs())
    assert len(pairs) >= 10
    checked = 0
    for a, b in pairs:
        reference, candidate = read_c3d(a), read_c3d(b)
        for raw in PAPER_OPTIONS:
            options = parse_options(raw)
            if not pipeline.is_paper(options, reference, candidate):
                continue
            stored = _fast(reference, candidate, raw)
            model = ComparisonResult.model_validate_json(stored)
            assert stored == model.to_json(), (a.name, b.name, raw)
            # ...and the model the analysis validates from its document is the same one.
            analysed = pipeline.analyse_with_curves(reference, candidate, options)
            assert analysed.result == model
            assert stored == _model_json(analysed)
            checked += 1
    assert checked >= 30


def _recording(positions: np.ndarray, labels: list[str], aside: tuple[str, ...]) -> Recording:
    found = recording(positions, labels)
    return dataclasses.replace(found, set_aside=tuple(SetAsidePoint(a, "angle") for a in aside))


@st.composite
def _pairs(draw: st.DrawFn) -> tuple[Recording, Recording]:
    """Two recordings with still, absent, overflowing and one-sample markers, gaps, and
    labels only one of them has."""
    frames = draw(st.integers(1, 40))
    markers = draw(st.integers(1, 6))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    sides = []
    for _ in range(2):
        x = rng.normal(0.0, draw(st.sampled_from([1.0, 100.0, 1e150])), (frames, markers, 3))
        for j in range(markers):
            match draw(st.sampled_from(["moves", "still", "absent", "gappy", "one", "axis"])):
                case "still":
                    x[:, j] = x[0, j]
                case "absent":
                    x[:, j] = np.nan
                case "gappy":
                    x[rng.random(frames) < 0.5, j] = np.nan
                case "one":
                    x[1:, j] = np.nan
                case "axis":
                    x[:, j, draw(st.integers(0, 2))] = 7.0
        sides.append(x)
    labels = [f"M{j}" for j in range(markers)]
    other = list(labels)
    if markers > 1 and draw(st.booleans()):
        other[-1] = "ONLY_IN_CANDIDATE"
    aside = tuple(draw(st.lists(st.sampled_from(["LHipAngles", "RKneeAngles"]), max_size=2)))
    return _recording(sides[0], labels, aside), _recording(sides[1], other, ())


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(pair=_pairs(), raw=st.sampled_from(PAPER_OPTIONS[:3]))
def test_generated_recordings_give_the_models_bytes(
    pair: tuple[Recording, Recording], raw: dict[str, Any] | None
) -> None:
    reference, candidate = pair
    options = parse_options(raw)
    assert pipeline.is_paper(options, reference, candidate)
    try:
        stored = _fast(reference, candidate, raw)
    except NothingToCompare:
        return  # no sample counts: nothing is stored
    assert stored == ComparisonResult.model_validate_json(stored).to_json()
    assert stored == _model_json(pipeline.analyse_with_curves(reference, candidate, options))


def test_a_document_needs_every_required_field_and_no_other() -> None:
    reference = _recording(np.arange(30.0).reshape(5, 2, 3), ["A", "B"], ())
    analysed = pipeline.analyse_with_curves(reference, reference, parse_options(None))
    document = analysed.result.to_dict()
    assert document_json(document) == analysed.to_json()
    with pytest.raises(KeyError, match="per_marker"):
        document_json({k: v for k, v in document.items() if k != "per_marker"})
    with pytest.raises(ValueError, match="surprise"):
        document_json({**document, "surprise": 1})
    # A field with a default may be left out: the model's default is written.
    assert document_json({k: v for k, v in document.items() if k != "curves"}) == document_json(
        document
    )
