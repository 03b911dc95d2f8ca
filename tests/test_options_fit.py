"""Options checked against the stored recordings at request time (issue 12, finding 5)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from services.analysis.errors import OptionsNotApplicable
from services.analysis.selection import apply_window
from services.c3d.recording import Recording
from services.errors import InvalidOptions
from services.options import WindowOptions, parse_options
from services.options_fit import StoredRecording, kept_frames, option_problems

# 10 s at 50 Hz, as stored; a 100 Hz candidate of 5 s.
REFERENCE = StoredRecording(markers=["LASI", "RASI", "LKNE"], frames=500, rate_hz=50.0)
CANDIDATE = StoredRecording(markers=["LASI", "RASI", "LKNE"], frames=500, rate_hz=100.0)


def _fields(options: dict[str, object]) -> list[str]:
    return [p.field for p in option_problems(parse_options(options), REFERENCE, CANDIDATE)]


def test_options_that_fit_raise_nothing() -> None:
    options = {
        "window": {"reference": {"start_s": 1.0, "end_s": 9.0}, "candidate": {"end_s": 4.99}},
        "preprocess": {"lowpass": {"cutoff_hz": 24.9}},
    }
    assert _fields(options) == []


@pytest.mark.parametrize(
    ("window", "field"),
    [
        ({"reference": {"start_s": 10.0}}, "window.reference.start_s"),  # frame 500 of 0..499
        ({"reference": {"start_s": 9.97}}, "window.reference"),  # keeps frame 499 only
        ({"candidate": {"start_s": 5.0}}, "window.candidate.start_s"),
        ({"candidate": {"start_s": 1e6}}, "window.candidate.start_s"),
        ({"reference": {"start_s": 2.0, "end_s": 2.01}}, "window.reference"),
    ],
)
def test_a_window_past_the_end_names_the_field(window: dict[str, object], field: str) -> None:
    assert _fields({"window": window}) == [field]


def test_a_window_is_judged_exactly_as_the_run_cuts_it() -> None:
    # Independent check: the run's own apply_window refuses exactly the windows
    # kept_frames says keep fewer than 2 frames, over many random windows.
    rng = np.random.default_rng(12)
    recording = Recording(
        positions_mm=np.zeros((37, 1, 3)),
        labels=("M",),
        match_keys=("M",),
        rate_hz=12.5,
        first_frame=1,
        units="mm",
    )
    for _ in range(2000):
        start = float(rng.choice([rng.uniform(0, 3.2), round(rng.uniform(0, 3.2), 2)]))
        end = start + float(rng.uniform(1e-3, 1.0))
        window = WindowOptions(start_s=start, end_s=end)
        lo, hi = kept_frames(window, recording.frames, recording.rate_hz)
        try:
            _, kept = apply_window(recording, window, "reference")
        except OptionsNotApplicable:
            assert lo >= recording.frames or hi - lo < 2, (start, end)
        else:
            assert (kept.start, kept.stop) == (lo, hi), (start, end)


@pytest.mark.parametrize(
    ("cutoff_hz", "resample", "problem"),
    [
        (25.0, True, "reference's Nyquist frequency (25 Hz at 50 Hz)"),  # at Nyquist
        (40.0, False, "reference's Nyquist frequency (25 Hz at 50 Hz)"),
        (24.0, True, None),  # the candidate is resampled to 50 Hz first
    ],
)
def test_a_cutoff_at_or_above_nyquist_names_the_cutoff(
    cutoff_hz: float, resample: bool, problem: str | None
) -> None:
    options = {"preprocess": {"resample": resample, "lowpass": {"cutoff_hz": cutoff_hz}}}
    found = option_problems(parse_options(options), REFERENCE, CANDIDATE)
    if problem is None:
        assert found == []
    else:
        assert [p.field for p in found] == ["preprocess.lowpass.cutoff_hz"]
        assert problem in found[0].message


def test_without_resampling_the_candidate_is_filtered_at_its_own_rate() -> None:
    slow = dataclasses.replace(CANDIDATE, rate_hz=30.0)
    options = parse_options({"preprocess": {"resample": False, "lowpass": {"cutoff_hz": 20.0}}})
    (problem,) = option_problems(options, REFERENCE, slow)
    assert "candidate's Nyquist frequency (15 Hz at 30 Hz)" in problem.message


@pytest.mark.parametrize(
    ("options", "field"),
    [
        ({"window": {"reference": {"start_s": 1e308}}}, "window.reference.start_s"),
        ({"window": {"candidate": {"end_s": 1e300}}}, "window.candidate.end_s"),
        ({"window": {"reference": {"start_s": math.inf}}}, "window.reference.start_s"),
        ({"time": {"mode": "lag", "max_lag_s": 1e308}}, "time.max_lag_s"),
        ({"time": {"mode": "dtw", "dtw_window_s": 1e10}}, "time.dtw_window_s"),
        ({"cycles": {"mode": "auto", "max_period_s": 1e200}}, "cycles.max_period_s"),
        ({"preprocess": {"lowpass": {"cutoff_hz": 1e308}}}, "preprocess.lowpass.cutoff_hz"),
        ({"markers": {"weights": {"LASI": 1e308}}}, "markers.weights.LASI"),
    ],
)
def test_overflowing_numbers_are_refused_by_the_options_model(
    options: dict[str, object], field: str
) -> None:
    with pytest.raises(InvalidOptions) as refused:
        parse_options(options)
    assert [e.field for e in refused.value.errors] == [field]


def test_a_million_seconds_times_any_rate_stays_finite() -> None:
    # The bound is what keeps start_s * rate_hz from overflowing in the run.
    window = parse_options({"window": {"reference": {"start_s": 1e6}}}).window.reference
    assert window.start_s is not None
    assert math.isfinite(window.start_s * 1e6)
    assert kept_frames(window, 500, 1e6)[0] == 10**12
