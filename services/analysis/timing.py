"""Alignment in time: a constant lag by pooled Pearson r, and dynamic time warping.

``reference`` and ``candidate`` are ``(frames, markers, 3)`` float64 arrays in
mm, NaN for a missing sample (its three axes NaN together), with the same
markers in the same column order (already paired). A sample counts only where
its three coordinates are finite. Inputs are never modified.

Lag convention: ``lag`` is positive when the candidate starts later, i.e.
candidate frame ``i + lag`` shows what reference frame ``i`` shows. A candidate
made by dropping the reference's first 12 frames (``reference[12:]``) has lag
-12; one made by prepending 12 frames has lag +12.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from dtaidistance import dtw as _dtw
from dtaidistance import dtw_cc as _dtw_cc  # noqa: F401  # fail at import, not slowly, without C

from services.indicators.breakdown import pearson as _pearson
from services.indicators.errors import NoOverlappingSamples
from services.indicators.kernel import marker_sums

# Lags whose FFT r lies this close to the best are recomputed exactly (the
# FFT's rounding in r is ~1e-13 on centred data) ...
_FFT_MARGIN = 1e-9
# ... and exact r values this close count as a tie, settled by the smaller |lag|.
_TIE = 1e-12
# Share of a recording's energy under which an FFT variance is rounding of a zero one.
_FLAT = 1e-11

# Sakoe-Chiba band of the default DTW: this share of the longer recording.
DTW_WINDOW_SHARE = 0.10
# Cost budget of one DTW path search, in (cell x feature) operations. The C
# code does about 1.5e9 of them a second on this project's machines (3000 x
# 3000 frames, 150 features, 10 % band: 2.7e8, ~0.18 s); above the budget both
# series are decimated for the search.
DTW_BUDGET = 4.0e8
# The C search keeps a float64 cost matrix of one row per reference frame and
# one column per band cell: at most this many cells (200 MB).
DTW_CELLS = 2.5e7


def _check(reference: np.ndarray, candidate: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(reference, dtype=np.float64)
    y = np.asarray(candidate, dtype=np.float64)
    for name, a in (("reference", x), ("candidate", y)):
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"{name} must have shape (frames, markers, 3), not {a.shape}")
        if a.shape[0] == 0:
            raise ValueError(f"{name} has no frame")
    if x.shape[1] != y.shape[1]:
        raise ValueError(
            f"reference has {x.shape[1]} markers and candidate {y.shape[1]}: pair them first"
        )
    return x, y


# ---------------------------------------------------------------------------- lag


@dataclass(frozen=True, slots=True)
class LagResult:
    """The constant lag that maximises the pooled Pearson r (see ``find_lag``).

    ``lag_frames``: candidate frame i + lag matches reference frame i;
    ``pearson``: the paper's pooled r over the overlap at that lag;
    ``max_lag_frames``: the search covered |lag| <= this; ``overlap_frames``:
    frames in the overlap at that lag (present or not).
    """

    lag_frames: int
    pearson: float
    max_lag_frames: int
    overlap_frames: int

    def to_dict(self, rate_hz: float) -> dict[str, Any]:
        return {
            "lag_frames": self.lag_frames,
            "lag_s": self.lag_frames / rate_hz,
            "pearson": self.pearson,
            "max_lag_frames": self.max_lag_frames,
            "overlap_frames": self.overlap_frames,
        }


def overlap(
    reference: np.ndarray, candidate: np.ndarray, lag: int
) -> tuple[np.ndarray, np.ndarray]:
    """The overlapping frames at ``lag``: row i of the first pairs with row i of the second.

    Pairs reference frame i with candidate frame i + lag. Returns views
    ``(n, markers, 3)`` of each (n = 0 when they do not overlap).
    """
    lag = int(lag)
    start_ref, start_cand = max(0, -lag), max(0, lag)
    n = max(0, min(reference.shape[0] - start_ref, candidate.shape[0] - start_cand))
    return reference[start_ref : start_ref + n], candidate[start_cand : start_cand + n]


def _correlate(f: np.ndarray, g: np.ndarray, nfft: int, lags: np.ndarray) -> np.ndarray:
    """c[..., L] = Σ_i f[..., i] g[..., i + L] at each L in ``lags``, from the rows' rFFTs."""
    from scipy.fft import irfft  # on use, as in pearson_by_lag

    full = irfft(np.conj(f) * g, n=nfft, axis=-1)
    result: np.ndarray = full[..., lags % nfft]
    return result


def pearson_by_lag(
    reference: np.ndarray, candidate: np.ndarray, max_lag: int | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The pooled Pearson r of the overlap at every lag in [-max_lag, max_lag], by FFT.

    For a lag L and channel (marker, axis) c, over the frames i of the overlap
    where the marker is present in reference frame i and candidate frame i + L
    (N_c such pairs), with x the reference and y the candidate channel:
    C_xy = Σ xy - Σx Σy / N_c, C_xx = Σ x² - (Σx)² / N_c, C_yy likewise, and
    r(L) = Σ_c C_xy / sqrt(Σ_c C_xx Σ_c C_yy), the paper's pooled r with the
    means taken over each channel's counted pairs. Every sum at every lag is a
    cross-correlation of x p_x, x² p_x, p_x with y p_y, y² p_y, p_y (p the
    presence masks, x and y zero where missing), taken by FFT: O(channels · N
    log N). Σ_c Σ xy, Σ_c Σ x² and Σ_c Σ y² are needed only pooled, so their
    spectra are summed before the one inverse transform each. Channels are
    centred on their overall mean first (r does not change), which keeps the
    one-pass variances from cancelling.

    Returns ``(lags, r)``, int and float arrays; r is NaN where undefined (no
    counted pair, or no variance: a pooled variance below 1e-11 of the
    recording's whole centred energy Σ x² counts as none, since the FFT's
    rounding is of that order). Lags are limited to those with an overlap.
    """
    # On use: scipy.fft is a slow import that a frame-by-frame comparison never needs.
    from scipy.fft import irfft, next_fast_len, rfft

    x, y = _check(reference, candidate)
    nx, ny = x.shape[0], y.shape[0]
    limit = math.floor(min(nx, ny) / 2) if max_lag is None else int(max_lag)
    if limit < 0:
        raise ValueError(f"max_lag must be >= 0, not {max_lag}")
    lags = np.arange(max(-limit, -(nx - 1)), min(limit, ny - 1) + 1)
    # The circular correlation at L also holds the linear one at L ± nfft; that
    # is outside the support [-(nx - 1), ny - 1] for every searched |L| <= limit
    # once nfft >= max(nx, ny) + limit: no need for the full nx + ny - 1.
    nfft = next_fast_len(max(nx, ny) + max(-int(lags[0]), int(lags[-1])), real=True)

    def spectra(a: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        # Channel-major (markers, 3, frames) so that each transform reads contiguous rows.
        p = np.ascontiguousarray(np.isfinite(a).all(axis=2).T)
        v = np.where(p[:, None, :], np.ascontiguousarray(a.transpose(1, 2, 0)), 0.0)
        mean = v.sum(axis=2, keepdims=True) / np.maximum(p.sum(axis=1), 1)[:, None, None]
        v = np.where(p[:, None, :], v - mean, 0.0)
        square = v * v
        return (
            rfft(v, n=nfft, axis=-1),  # (markers, 3, bins)
            rfft(square.sum(axis=1), n=nfft, axis=-1),  # (markers, bins)
            rfft(p.astype(np.float64), n=nfft, axis=-1),  # (markers, bins)
            float(square.sum()),
        )

    fx, fx2, fpx, energy_x = spectra(x)
    fy, fy2, fpy, energy_y = spectra(y)
    n = np.rint(_correlate(fpx, fpy, nfft, lags))[:, None, :]  # (markers, 1, lags)
    sx = _correlate(fx, fpy[:, None, :], nfft, lags)
    sy = _correlate(fpx[:, None, :], fy, nfft, lags)
    pooled = np.stack(
        [
            (np.conj(fx) * fy).sum(axis=(0, 1)),
            (np.conj(fx2) * fpy).sum(axis=0),
            (np.conj(fpx) * fy2).sum(axis=0),
        ]
    )
    sxy, sxx, syy = irfft(pooled, n=nfft, axis=-1)[:, lags % nfft]
    counted = n > 0
    safe = np.where(counted, n, 1.0)
    cxy = sxy - np.where(counted, sx * sy / safe, 0.0).sum(axis=(0, 1))
    cxx = sxx - np.where(counted, sx * sx / safe, 0.0).sum(axis=(0, 1))
    cyy = syy - np.where(counted, sy * sy / safe, 0.0).sum(axis=(0, 1))
    # The FFT's rounding is relative to the whole recording's energy, so a
    # variance this small next to it is rounding, not movement: r is undefined
    # there, as it is for the exact sums. (Rounding can also push a zero one
    # a hair below 0.)
    cxx = np.where(cxx <= _FLAT * energy_x, 0.0, cxx)
    cyy = np.where(cyy <= _FLAT * energy_y, 0.0, cyy)
    r = _pearson(cxy, cxx, cyy)
    return lags, r


def _exact_pearson(x: np.ndarray, y: np.ndarray) -> float:
    """The paper's pooled r of two same-length arrays, by the project's two-pass kernel."""
    columns = np.arange(x.shape[1], dtype=np.uintp)
    sums = marker_sums(x, y, columns, columns, x.shape[0]).sums_mm2
    r = _pearson(sums[1].sum(), sums[2].sum(), sums[3].sum())
    return float(r)


def find_lag(reference: np.ndarray, candidate: np.ndarray, max_lag: int | None = None) -> LagResult:
    """The lag in [-max_lag, max_lag] with the largest pooled Pearson r of the overlap.

    Candidate frame i + lag matches reference frame i (positive: the candidate
    starts later). ``max_lag`` defaults to floor(min(frames_ref, frames_cand) / 2).
    r at every lag comes from ``pearson_by_lag`` (FFT); the lags within 1e-9 of
    the best are recomputed exactly with the indicator kernel, the largest
    exact r wins, and values within 1e-12 tie, settled by the smaller |lag|
    (then the negative one). The reported r is the exact one.

    Raises ``NoOverlappingSamples`` when r is undefined at every lag (no marker
    present in both at any lag, or nothing moves).
    """
    x, y = _check(reference, candidate)
    lags, r = pearson_by_lag(x, y, max_lag)
    limit = math.floor(min(x.shape[0], y.shape[0]) / 2) if max_lag is None else int(max_lag)
    defined = np.isfinite(r)
    if not defined.any():
        raise NoOverlappingSamples(
            f"the pooled Pearson r is undefined at every lag within ±{limit} frames: "
            "no marker is present and moving in both recordings over any overlap"
        )
    best = float(np.max(r[defined]))
    near = lags[defined & (r >= best - _FFT_MARGIN)]
    exact = [(_exact_pearson(*overlap(x, y, int(lag))), int(lag)) for lag in near]
    exact = [(v, lag) for v, lag in exact if math.isfinite(v)]
    if not exact:
        # The exact kernel found every near-best lag flat where the FFT saw
        # rounding-sized movement: keep the FFT's verdict.
        exact = [(float(r[lags == lag][0]), int(lag)) for lag in near]
    top = max(v for v, _ in exact)
    chosen, value = min(
        ((lag, v) for v, lag in exact if v >= top - _TIE),
        key=lambda item: (abs(item[0]), item[0]),
    )
    frames = overlap(x, y, chosen)[0].shape[0]
    return LagResult(lag_frames=chosen, pearson=value, max_lag_frames=limit, overlap_frames=frames)


# ---------------------------------------------------------------------------- DTW


@dataclass(frozen=True, eq=False)
class DtwResult:
    """A DTW alignment and its distance (see ``dtw``).

    ``path``: ``(K, 2)`` int, (reference frame, candidate frame) pairs from
    (0, 0) towards the last frames, both non-decreasing; ``distance_mm``:
    sqrt(Σ_pairs Σ_markers |x_m(i) - y_m(j)|²); ``normalised_distance_mm``:
    sqrt(that sum / (K · markers)), the RMS per-marker distance along the path;
    ``window_frames``: the Sakoe-Chiba band used (None: unconstrained);
    ``downsample``: the path searched on every ``downsample``-th frame;
    ``reference_frames`` / ``candidate_frames``: the lengths aligned.
    """

    distance_mm: float
    normalised_distance_mm: float
    path: np.ndarray
    window_frames: int | None
    downsample: int
    reference_frames: int
    candidate_frames: int

    def path_summary(self, rate_hz: float) -> dict[str, Any]:
        """Path length, ends, deviation from the diagonal, and the path at <= 101 points.

        Deviation of pair (i, j): |i - j · n_ref / n_cand| reference frames, and
        that over ``rate_hz`` in seconds.
        """
        i, j = self.path[:, 0], self.path[:, 1]
        deviation = np.abs(i - j * (self.reference_frames / self.candidate_frames))
        picks = np.unique(np.rint(np.linspace(0, len(i) - 1, min(len(i), 101))).astype(int))
        return {
            "length": len(i),
            "start": [int(i[0]), int(j[0])],
            "end": [int(i[-1]), int(j[-1])],
            "max_deviation_frames": float(deviation.max()),
            "mean_deviation_frames": float(deviation.mean()),
            "max_deviation_s": float(deviation.max()) / rate_hz,
            "mean_deviation_s": float(deviation.mean()) / rate_hz,
            "reference_frames": i[picks].tolist(),
            "candidate_frames": j[picks].tolist(),
        }

    def to_dict(self, rate_hz: float) -> dict[str, Any]:
        return {
            "distance_mm": self.distance_mm,
            "normalised_distance_mm": self.normalised_distance_mm,
            "window_frames": self.window_frames,
            "window_s": None if self.window_frames is None else self.window_frames / rate_hz,
            "downsample": self.downsample,
            "path": self.path_summary(rate_hz),
        }


def _features(x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(frames, markers * 3)`` copies, a missing sample set to its channel's mean.

    The mean is that recording's over the channel's present frames; for a
    channel never present in one recording, the other's mean (so it adds
    nothing to the distance there); never present in either, 0.
    """
    fx = x.reshape(x.shape[0], -1).copy()
    fy = y.reshape(y.shape[0], -1).copy()
    present_x = np.repeat(np.isfinite(x).all(axis=2), 3, axis=1)
    present_y = np.repeat(np.isfinite(y).all(axis=2), 3, axis=1)

    def mean(f: np.ndarray, p: np.ndarray) -> np.ndarray:
        counts = p.sum(axis=0)
        total = np.where(p, f, 0.0).sum(axis=0)
        return np.where(counts > 0, total / np.maximum(counts, 1), np.nan)

    mx, my = mean(fx, present_x), mean(fy, present_y)
    mx, my = np.where(np.isnan(mx), my, mx), np.where(np.isnan(my), mx, my)
    mx, my = np.nan_to_num(mx), np.nan_to_num(my)
    fx = np.where(present_x, fx, mx)
    fy = np.where(present_y, fy, my)
    return np.ascontiguousarray(fx), np.ascontiguousarray(fy)


def _decimated(n: int, step: int) -> np.ndarray:
    picks = np.arange(0, n, step)
    return picks if picks[-1] == n - 1 else np.append(picks, n - 1)


def dtw(
    reference: np.ndarray, candidate: np.ndarray, window_frames: int | None = None
) -> DtwResult:
    """Dynamic time warping of the whole multi-marker trajectory.

    A frame's feature vector is every marker's x, y, z (markers · 3 values, mm);
    a missing sample is replaced by its channel's mean (see ``_features``), so
    gaps cost what a marker standing at its mean position would. The local cost
    of pairing reference frame i with candidate frame j is the squared
    Euclidean distance of the feature vectors, Σ_m |x_m(i) - y_m(j)|², and the
    path minimises its sum: it is the path of ``distance_mm`` below.

    The path search is dtaidistance's C ``warping_path`` (ndim) inside a
    Sakoe-Chiba band of ``window_frames``, in dtaidistance's sense: pair (i, j)
    is allowed when i - max(0, n_ref - n_cand) - w < j < i + max(0, n_cand -
    n_ref) + w, a band around both the main diagonal and the one ending at the
    last frames. ``None`` means the default, max(ceil(10 % of the longer
    length), |n_ref - n_cand|); a window covering the longer length is an
    unconstrained DTW (``window_frames`` None in the result). Measured on 3000 x
    3000 frames of 50 markers (2 shared cores): unconstrained 0.8-1.5 s, the
    10 % band 0.13-0.2 s with the full features; reducing the features (to
    principal components) would be faster still but would search for a
    different path than the one whose distance is reported, so the band is the
    chosen economy. When the band's cost still
    exceeds ``DTW_BUDGET``, both series are decimated by the smallest integer
    factor that fits (every d-th frame and the last; the window scales with
    them) and the path is reported in the original frame numbers; likewise when
    the search's cost matrix would exceed ``DTW_CELLS`` cells (memory).

    ``distance_mm`` = sqrt(Σ_(i,j) in path Σ_m |x_m(i) - y_m(j)|²) over the
    filled features, recomputed here from the path; ``normalised_distance_mm`` =
    sqrt(that sum / (K · markers)), the RMS per-marker distance (mm) along the
    K pairs of the path.
    """
    x, y = _check(reference, candidate)
    nx, ny, markers = x.shape[0], y.shape[0], x.shape[1]
    if markers == 0:
        raise ValueError("no marker to align")
    longest = max(nx, ny)
    if window_frames is None:
        window = max(math.ceil(DTW_WINDOW_SHARE * longest), abs(nx - ny), 1)
    elif window_frames < 1:
        raise ValueError(f"window_frames must be >= 1, not {window_frames}")
    else:
        window = int(window_frames)
    band = min(longest, 2 * window + abs(nx - ny))
    cells = min(nx, ny) * band
    # Decimating both by d divides cells (and the window) by d each way: d².
    step = max(1, math.ceil(math.sqrt(max(cells * markers * 3 / DTW_BUDGET, cells / DTW_CELLS))))
    fx, fy = _features(x, y)
    ix, iy = _decimated(nx, step), _decimated(ny, step)
    sx, sy = np.ascontiguousarray(fx[ix]), np.ascontiguousarray(fy[iy])
    w_search = math.ceil(window / step)
    unconstrained = w_search >= max(len(ix), len(iy))
    kwargs: dict[str, Any] = {} if unconstrained else {"window": w_search}
    found = _dtw.warping_path_fast(sx, sy, **kwargs)
    steps = np.asarray(found, dtype=np.intp).reshape(-1, 2)
    path = np.column_stack((ix[steps[:, 0]], iy[steps[:, 1]]))
    diff = fx[path[:, 0]] - fy[path[:, 1]]
    total = float(np.einsum("ij,ij->", diff, diff))
    return DtwResult(
        distance_mm=math.sqrt(total),
        normalised_distance_mm=math.sqrt(total / (len(path) * markers)),
        path=path,
        window_frames=None if unconstrained else window,
        downsample=step,
        reference_frames=nx,
        candidate_frames=ny,
    )


def warp(
    reference: np.ndarray, candidate: np.ndarray, path: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Both arrays indexed along ``path`` (``(K, 2)``: reference frame, candidate frame).

    Returns ``(reference[path[:, 0]], candidate[path[:, 1]])``, K frames each, row k
    of one paired with row k of the other.
    """
    p = np.asarray(path)
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"path must have shape (K, 2), not {p.shape}")
    return np.asarray(reference)[p[:, 0]], np.asarray(candidate)[p[:, 1]]
