"""``analyse``: each option does what it says, checked against what the test constructs."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from services.analysis.errors import OptionsNotApplicable
from services.analysis.pipeline import analyse
from services.c3d.labels import match_keys
from services.c3d.recording import Recording
from services.indicators import compare
from services.options import parse_options
from services.synth.rowing import synth_rowing


def _rower(seed: int = 1, **kwargs: Any) -> Recording:
    synth = synth_rowing(strokes=6, rate_hz=100.0, noise_mm=0.5, seed=seed, **kwargs)
    return synth.as_recording()


def _run(reference: Recording, candidate: Recording, **options: Any) -> dict[str, Any]:
    return analyse(reference, candidate, parse_options(options)).to_dict()


def _digits12(value: float) -> float:
    return float(f"{value:.12g}")


def test_default_options_give_the_papers_result_and_the_fuller_indicators_beside_it() -> None:
    reference, candidate = _rower(1), _rower(2, variability=0.03)
    paper = compare(reference, candidate).to_dict()
    result = _run(reference, candidate)
    for key in ("frames_compared", "markers_compared", "warnings", "unmatched"):
        assert result[key] == paper[key]
    # The result keeps the paper's own numbers to 12 significant digits, exactly.
    assert result["coverage"] == _digits12(paper["coverage"])
    for key in ("pearson", "mse", "rmse"):
        assert result["indicators"][key] == _digits12(paper["indicators"][key])
    for got, want in zip(result["per_marker"], paper["per_marker"], strict=True):
        assert got["label"] == want["label"]
        assert got["pearson"] == _digits12(want["pearson"])
        assert got["mse"] == _digits12(want["mse"])
        assert {"mae", "cmc", "linear_fit", "rmse_pct_rom"} <= got.keys()
    n = paper["frames_compared"]
    assert result["alignment"] == {"time": {"mode": "none", "frames": n}, "space": {"mode": "none"}}


def test_rigid_alignment_undoes_a_rotation_and_reports_it() -> None:
    reference = _rower(1)
    turn = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    moved = reference.positions_mm @ turn.T + np.array([500.0, -200.0, 10.0])
    candidate = dataclasses.replace(reference, positions_mm=moved)

    plain = _run(reference, candidate)
    rigid = _run(reference, candidate, space={"mode": "rigid"})

    space = rigid["alignment"]["space"]
    assert space["rotation_deg"] == pytest.approx(30.0, abs=1e-9)
    assert space["rms_residual_mm"] == pytest.approx(0.0, abs=1e-9)
    assert rigid["indicators"]["mse"] == pytest.approx(0.0, abs=1e-15)
    assert plain["indicators"]["mse"] > 1e4


def test_translation_removes_each_recordings_mean_position() -> None:
    reference = _rower(1)
    candidate = dataclasses.replace(reference, positions_mm=reference.positions_mm + 250.0)
    result = _run(reference, candidate, space={"mode": "translation"})
    offsets = result["alignment"]["space"]
    assert np.subtract(offsets["candidate_offset_mm"], offsets["reference_offset_mm"]) == (
        pytest.approx([250.0] * 3)
    )
    assert result["indicators"]["mse"] == pytest.approx(0.0, abs=1e-18)


def test_a_mirrored_candidate_is_flagged_on_the_reflected_axis() -> None:
    reference = _rower(1)
    mirrored = reference.positions_mm.copy()
    mirrored[..., 0] *= -1.0
    result = _run(reference, dataclasses.replace(reference, positions_mm=mirrored))
    mirror = result["mirror"]
    assert mirror["best_axis"] == "x" and mirror["suspected"] is True
    assert mirror["reflected"]["x"] == pytest.approx(1.0, abs=1e-12)


def test_label_map_subset_and_weights_choose_what_is_compared() -> None:
    reference = _rower(1)
    renamed = [f"ATHLETE:{label.lower()}_x" for label in reference.labels]
    candidate = dataclasses.replace(
        _rower(2), labels=tuple(renamed), match_keys=match_keys(renamed)
    )
    mapping = dict(zip(reference.labels, renamed, strict=True))
    subset = ["HANDLE", "LWRI", "RWRI"]

    mapped = _run(reference, candidate, markers={"map": mapping})
    assert mapped["markers_compared"] == reference.markers
    chosen = _run(reference, candidate, markers={"map": mapping, "subset": subset})
    assert [m["label"] for m in chosen["per_marker"]] == subset
    # Weight 0 on two of three markers: the pooled MSE is the third marker's.
    weighted = _run(
        reference,
        candidate,
        markers={"map": mapping, "subset": subset, "weights": {"LWRI": 0, "RWRI": 0}},
    )
    handle = next(m for m in chosen["per_marker"] if m["label"] == "HANDLE")
    assert weighted["weighted"] is True
    assert weighted["indicators"]["mse"] == pytest.approx(handle["mse"], rel=1e-12)


def test_windows_cut_each_recording_to_its_seconds() -> None:
    reference = _rower(1)
    result = _run(
        reference,
        reference,
        window={"reference": {"start_s": 1.0, "end_s": 3.0}, "candidate": {"start_s": 1.0}},
    )
    assert result["window"]["reference"] == {
        "start_frame": 100,
        "end_frame": 300,
        "start_s": 1.0,
        "end_s": 3.0,
    }
    assert result["frames_compared"] == 201
    assert result["indicators"]["pearson"] == pytest.approx(1.0, abs=1e-12)


def test_gap_filling_reports_what_it_filled() -> None:
    reference = _rower(1)
    holed = reference.positions_mm.copy()
    holed[50:54, 0] = np.nan  # 4 frames
    holed[200:260, 1] = np.nan  # 60 frames: longer than the limit
    candidate = dataclasses.replace(reference, positions_mm=holed)
    result = _run(candidate, reference, preprocess={"fill_gaps": {"max_frames": 10}})
    filled = result["preprocessing"]["gap_fill"]["reference"]
    assert (filled["samples_filled"], filled["gaps_filled"], filled["gaps_left"]) == (4, 1, 1)


def test_dtw_follows_a_slower_repetition() -> None:
    reference = _rower(1)
    slower = _rower(1, stroke_rate_spm=24.0)
    plain = _run(reference, slower)
    warped = _run(reference, slower, time={"mode": "dtw"})
    time = warped["alignment"]["time"]
    assert time["mode"] == "dtw" and time["path"]["length"] >= slower.frames
    assert warped["indicators"]["rmse"] < plain["indicators"]["rmse"] / 3


def test_options_a_recording_cannot_satisfy_are_refused_with_the_reason() -> None:
    reference = _rower(1)
    with pytest.raises(OptionsNotApplicable, match="Nyquist"):
        _run(reference, reference, preprocess={"lowpass": {"cutoff_hz": 60}})
    with pytest.raises(OptionsNotApplicable, match="NOSE"):
        _run(reference, reference, markers={"subset": ["NOSE"]})
    with pytest.raises(OptionsNotApplicable, match="window"):
        _run(reference, reference, window={"candidate": {"start_s": 999}})
