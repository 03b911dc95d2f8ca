"""Pair the markers of two recordings whose labels differ (``markers.auto_map``).

Stages, each taking only what the earlier ones left (reference order kept):

1. ``map``: the explicit ``markers.map`` entries (reference label -> candidate
   label) always win.
2. ``label``: equal match keys (``services.c3d.labels``: case, spaces and the
   subject prefix ignored), as every comparison pairs markers.
3. ``name``: equal once separators (space ``_`` ``.`` ``-``) are removed too:
   ``L_THIGH_1`` = ``l.thigh.1`` = ``LThigh1``.
4. ``synonym``: the same landmark and side in the synonym table
   (``marker_synonyms.toml``: Plug-in Gait, Helen Hayes, CAST / IOR, Qualisys
   sports): ``LASI`` = ``L_ASIS`` = ``L.IAS`` = ``LeftASIS``; ``RHEE`` =
   ``R_HEEL`` = ``RCAL``. A landmark named by two labels of one recording is
   ambiguous by name and goes on to the next stage.
5. ``trajectory``: the rest, by where they move. The reference is sampled at
   ``TRAJECTORY_SAMPLES`` evenly spaced instants over its whole length, the
   candidate at the same instants through a time warp (its instant
   ``scale * t + offset``, for two trials rarely start in the same phase or
   run at the same pace). With at least 3 pairs already made, each instant's
   centroid of those paired markers is removed from both, and the warp
   (``scale`` 0.8..1.25, ``offset`` -0.25..0.25, searched on a coarse then a
   fine grid) and the rotation (Kabsch, ``services.analysis.spatial``) are
   those with the smallest residual on the paired markers. With fewer, each
   frame's centroid of all markers is removed and, since labs differ by a
   swap or flip of axes (z up or y up, the walkway walked either way), the
   candidate takes whichever of the 24 rotations mapping lab axes onto lab
   axes gives the cheapest assignment. The cost of pairing reference marker
   ``i`` with candidate marker ``j`` is the RMS distance between their
   trajectories over the instants where both are present, ``d(i, j)``; the
   Hungarian algorithm (``scipy.optimize.linear_sum_assignment``) minimises the
   total. The fit is then redone on the named pairs plus the confident
   trajectory pairs, and the assignment again, until the confident set no
   longer changes (at most ``REFIT_ROUNDS``).

Confidence of a trajectory pair ``(i, j)``: ``1 - d(i, j) / a`` (clipped to
[0, 1]), where ``a`` is the smallest alternative for either marker,
``min(min_{j' != j} d(i, j'), min_{i' != i} d(i', j))`` over every marker of
the other recording (paired or not). 0.5 means the pair is twice as close as
anything else either marker could pair with. Pairs from the name stages have
confidence 1. A trajectory pair is kept when its confidence reaches
``CONFIDENCE_THRESHOLD`` (0.5) and its distance is at most
``OUTLIER_FACTOR`` (4) times the median distance of the confident pairs;
otherwise it is ambiguous: left out, with a warning naming it, never guessed.
"""

from __future__ import annotations

import itertools
import math
import re
import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from typing import Any, Literal

import numpy as np

from services.analysis.errors import OptionsNotApplicable
from services.analysis.spatial import RigidTransform, kabsch, remove_centroid_path
from services.c3d.labels import match_keys, strip_prefix
from services.c3d.recording import Recording

PairedBy = Literal["map", "label", "name", "synonym", "trajectory"]

CONFIDENCE_THRESHOLD = 0.5
OUTLIER_FACTOR = 4.0
TRAJECTORY_SAMPLES = 200
REFIT_ROUNDS = 3
# Fewer shared instants than this share of the samples and the distance is not
# taken (a marker seen only at the start of one trial and the end of the other).
MIN_SHARED_SHARE = 0.2

_SEPARATORS = re.compile(r"[\s_.\-]+")
_SIDE_WORDS = {"l": "L", "left": "L", "r": "R", "right": "R"}
# Side prefixes written without a separator, longest first ("leftasis" before "l").
_GLUED_SIDES = (("left", "L"), ("right", "R"), ("l", "L"), ("r", "R"))


@dataclass(frozen=True, slots=True)
class MarkerPair:
    reference: str  # label as stored in the reference
    candidate: str  # label as stored in the candidate
    by: PairedBy
    confidence: float  # 1 for map / label / name / synonym; see the module docstring
    distance_mm: float | None = None  # trajectory pairs: d(i, j)

    def to_dict(self) -> dict[str, Any]:
        return {
            "reference": self.reference,
            "candidate": self.candidate,
            "by": self.by,
            "confidence": self.confidence,
            "distance_mm": self.distance_mm,
        }


@dataclass(frozen=True, slots=True)
class MarkerMapping:
    """The pairs, and what was left out and why."""

    pairs: tuple[MarkerPair, ...]  # reference order
    ambiguous: tuple[MarkerPair, ...]  # best trajectory guesses that were not kept
    unpaired_reference: tuple[str, ...]
    unpaired_candidate: tuple[str, ...]
    warnings: tuple[str, ...]
    alignment: RigidTransform | None = field(default=None)  # candidate -> reference, centred
    time_warp: TimeWarp | None = None

    def as_map(self) -> dict[str, str]:
        """Reference label -> candidate label for every pair (``markers.map`` form)."""
        return {p.reference: p.candidate for p in self.pairs}

    def to_dict(self) -> dict[str, Any]:
        return {
            "pairs": [p.to_dict() for p in self.pairs],
            "ambiguous": [p.to_dict() for p in self.ambiguous],
            "unpaired_reference": list(self.unpaired_reference),
            "unpaired_candidate": list(self.unpaired_candidate),
            "confidence_threshold": CONFIDENCE_THRESHOLD,
            "warnings": list(self.warnings),
        }


# --- names -----------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class Landmark:
    name: str
    sided: bool
    sources: tuple[str, ...]


def _words(label: str) -> list[str]:
    bare = strip_prefix(label.strip())[1].casefold()
    return [w for w in _SEPARATORS.split(bare) if w]


def normalised_name(label: str) -> str:
    """Case-folded, without subject prefix and separators: ``Ben:L_Thigh.1`` -> ``lthigh1``."""
    return "".join(_words(label))


@cache
def synonym_table() -> dict[str, Landmark]:
    """Name (normalised, without side) -> landmark, from ``marker_synonyms.toml``."""
    text = resources.files("services.analysis").joinpath("marker_synonyms.toml").read_text()
    table: dict[str, Landmark] = {}
    for name, entry in tomllib.loads(text).items():
        landmark = Landmark(
            name=name, sided=bool(entry["sided"]), sources=tuple(entry.get("sources", ()))
        )
        for synonym in entry["names"]:
            key = normalised_name(synonym)
            if key in table:
                # One meaning per name, or the table would pair by accident.
                raise ValueError(f"marker synonym {key!r} is listed under two landmarks")
            table[key] = landmark
    return table


def landmark_of(label: str) -> tuple[str, str | None] | None:
    """``(landmark, side)`` of a label by the synonym table, side ``"L"``, ``"R"`` or None."""
    table = synonym_table()
    words = _words(label)
    if not words:
        return None
    joined = "".join(words)
    readings: list[tuple[str | None, str]] = [(None, joined)]
    if len(words) > 1 and words[0] in _SIDE_WORDS:
        readings.append((_SIDE_WORDS[words[0]], "".join(words[1:])))
    if len(words) > 1 and words[-1] in _SIDE_WORDS:
        readings.append((_SIDE_WORDS[words[-1]], "".join(words[:-1])))
    for word, glued in _GLUED_SIDES:
        if joined.startswith(word) and len(joined) > len(word):
            readings.append((glued, joined[len(word) :]))
    for side, body in readings:
        landmark = table.get(body)
        # A sided landmark needs its side, an unsided one must not have one.
        if landmark is not None and landmark.sided == (side is not None):
            return landmark.name, side
    return None


def _pair_by_key(
    keys_ref: Sequence[object | None],
    keys_cand: Sequence[object | None],
    ref_left: list[int],
    cand_left: list[int],
) -> list[tuple[int, int]]:
    """Pairs of remaining columns whose key is equal and unique on both sides."""
    by_ref: dict[object, list[int]] = {}
    by_cand: dict[object, list[int]] = {}
    for column in ref_left:
        if (key := keys_ref[column]) is not None:
            by_ref.setdefault(key, []).append(column)
    for column in cand_left:
        if (key := keys_cand[column]) is not None:
            by_cand.setdefault(key, []).append(column)
    return [
        (columns[0], by_cand[key][0])
        for key, columns in by_ref.items()
        if len(columns) == 1 and len(by_cand.get(key, ())) == 1
    ]


def _column(labels: Sequence[str], keys: Sequence[str], label: str) -> int | None:
    if label in labels:
        return list(labels).index(label)
    key = match_keys([label])[0]
    return list(keys).index(key) if key in keys else None


# --- trajectories ----------------------------------------------------------------------


def _cube_rotations() -> tuple[np.ndarray, ...]:
    """The 24 proper rotations that map lab axes onto lab axes (signed permutations, det +1).

    Labs differ by exactly these (z up or y up, x along the walkway one way or
    the other), so with no pair to fit, the best of them is the starting frame.
    """
    found = []
    for order in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            matrix = np.zeros((3, 3))
            for row, (column, sign) in enumerate(zip(order, signs, strict=True)):
                matrix[row, column] = sign
            if np.linalg.det(matrix) > 0.0:
                found.append(matrix)
    return tuple(found)


_ROTATIONS = _cube_rotations()


@dataclass(frozen=True, slots=True)
class TimeWarp:
    """Reference instant ``t`` (0..1 of its length) <-> candidate instant ``scale * t + offset``."""

    scale: float = 1.0
    offset: float = 0.0


# The searched warps: the candidate's share of its own trial that matches the
# reference's, and where it starts. Two trials of one movement rarely start in
# the same phase or run at the same pace, and a trajectory distance taken at
# mismatched phases is mostly that mismatch.
_SCALES = (0.8, 1.25)
_OFFSETS = (-0.25, 0.25)
_MIN_OVERLAP = 0.6


def _sample(positions_mm: np.ndarray, fractions: np.ndarray) -> np.ndarray:
    """Positions at fractional instants (0 = first frame, 1 = last), linear, NaN outside.

    As ``normalise_cycles``: NaN when either bracketing frame is missing.
    """
    frames = positions_mm.shape[0]
    t = fractions * (frames - 1)
    inside = (t >= -1e-9) & (t <= frames - 1 + 1e-9)
    t = np.clip(t, 0.0, frames - 1)
    below = np.minimum(np.floor(t).astype(np.intp), frames - 2)
    frac = (t - below)[:, None, None]
    before, after = positions_mm[below], positions_mm[below + 1]
    blended = (1.0 - frac) * before + frac * after
    out = np.where(frac == 0.0, before, np.where(frac == 1.0, after, blended))
    out[~inside] = np.nan
    sampled: np.ndarray = out
    return sampled


def _instants() -> np.ndarray:
    instants: np.ndarray = np.linspace(0.0, 1.0, TRAJECTORY_SAMPLES)
    return instants


def _warped(candidate_mm: np.ndarray, warp: TimeWarp) -> np.ndarray:
    return _sample(candidate_mm, warp.scale * _instants() + warp.offset)


def _centred_on(x: np.ndarray, columns: Sequence[int], present: np.ndarray) -> np.ndarray:
    """``x`` less each instant's centroid of ``columns`` where ``present`` (instants, k)."""
    chosen = x[:, list(columns)]
    counts = present.sum(axis=1)
    total = np.where(present[:, :, None], chosen, 0.0).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        centroid = total / counts[:, None]
    centroid[counts == 0] = np.nan
    centred: np.ndarray = x - centroid[:, None, :]
    return centred


@dataclass(frozen=True, slots=True)
class _Common:
    """Both recordings' trajectories in one frame, and how they got there."""

    reference: np.ndarray  # (instants, R, 3)
    candidate: np.ndarray  # (instants, C, 3)
    fit: RigidTransform | None
    warp: TimeWarp


def _fitted(
    ref: np.ndarray, cand: np.ndarray, pairs: Sequence[tuple[int, int]], warp: TimeWarp
) -> _Common | None:
    """Centred on each instant's centroid of the paired markers, candidate rotated by Kabsch."""
    ref_cols = [r for r, _ in pairs]
    cand_cols = [c for _, c in pairs]
    both = np.isfinite(ref[:, ref_cols]).all(axis=2) & np.isfinite(cand[:, cand_cols]).all(axis=2)
    ref_c = _centred_on(ref, ref_cols, both)
    cand_c = _centred_on(cand, cand_cols, both)
    try:
        fit = kabsch(ref_c[:, ref_cols], cand_c[:, cand_cols])
    except ValueError:
        # Collinear or too few shared samples: no frame can be fitted on them.
        return None
    return _Common(ref_c, fit.apply(cand_c), fit, warp)


def _best_fit(
    ref: np.ndarray, candidate_mm: np.ndarray, pairs: Sequence[tuple[int, int]]
) -> _Common | None:
    """The time warp and rigid fit with the smallest residual on ``pairs``.

    A coarse grid of warps, then a finer one around the best; each warp gets its
    own Kabsch fit, and the residual RMS decides (overlap of at least 60 %).
    """

    def grid(scales: np.ndarray, offsets: np.ndarray) -> _Common | None:
        best: _Common | None = None
        for scale in scales:
            for offset in offsets:
                start, end = offset, scale + offset
                overlap = min(end, 1.0) - max(start, 0.0)
                if overlap < _MIN_OVERLAP * scale:
                    continue
                warp = TimeWarp(float(scale), float(offset))
                common = _fitted(ref, _warped(candidate_mm, warp), pairs, warp)
                if common is not None and common.fit is not None:
                    residual = common.fit.rms_residual_mm
                    if best is None or best.fit is None or residual < best.fit.rms_residual_mm:
                        best = common
        return best

    coarse = grid(np.linspace(*_SCALES, 10), np.linspace(*_OFFSETS, 11))
    if coarse is None:
        return None
    step_s = (_SCALES[1] - _SCALES[0]) / 9
    step_o = (_OFFSETS[1] - _OFFSETS[0]) / 10
    fine = grid(
        coarse.warp.scale + np.linspace(-step_s, step_s, 7),
        coarse.warp.offset + np.linspace(-step_o, step_o, 7),
    )
    return fine or coarse


def _unpaired_start(
    ref: np.ndarray, candidate_mm: np.ndarray, ref_left: Sequence[int], cand_left: Sequence[int]
) -> _Common:
    """With no pair to fit on: each frame's centroid removed, the best lab-axis rotation."""
    ref_c, _ = remove_centroid_path(ref)
    cand_c, _ = remove_centroid_path(_warped(candidate_mm, TimeWarp()))
    best: tuple[float, np.ndarray] | None = None
    for rotation in _ROTATIONS:
        rotated = cand_c @ rotation.T
        distances = trajectory_distances_mm(ref_c, rotated)
        cost = sum(g.distance_mm for g in _assign(distances, ref_left, cand_left))
        if best is None or cost < best[0]:
            best = (cost, rotated)
    assert best is not None
    return _Common(ref_c, best[1], None, TimeWarp())


def trajectory_distances_mm(ref: np.ndarray, cand: np.ndarray) -> np.ndarray:
    """``d(i, j)``: RMS distance between ``ref[:, i]`` and ``cand[:, j]`` over shared instants.

    ``ref``: ``(instants, R, 3)``, ``cand``: ``(instants, C, 3)`` in one frame.
    Returns ``(R, C)``; ``inf`` where fewer than ``MIN_SHARED_SHARE`` of the
    instants have both.
    """
    instants = ref.shape[0]
    out = np.full((ref.shape[1], cand.shape[1]), np.inf)
    cand_present = np.isfinite(cand).all(axis=2)
    for i in range(ref.shape[1]):
        squared = ((cand - ref[:, i : i + 1]) ** 2).sum(axis=2)  # (instants, C)
        shared = cand_present & np.isfinite(ref[:, i]).all(axis=1)[:, None]
        counts = shared.sum(axis=0)
        total = np.where(shared, squared, 0.0).sum(axis=0)
        ok = counts >= max(1, math.ceil(MIN_SHARED_SHARE * instants))
        out[i, ok] = np.sqrt(total[ok] / counts[ok])
    return out


def pair_confidence(distances: np.ndarray, i: int, j: int) -> float:
    """``1 - d(i, j) / a`` with ``a`` the nearest alternative of either marker (see above)."""
    d = float(distances[i, j])
    row = np.delete(distances[i], j)
    column = np.delete(distances[:, j], i)
    alternative = float(min(row.min(initial=np.inf), column.min(initial=np.inf)))
    if not math.isfinite(d):
        return 0.0
    if not math.isfinite(alternative):
        return 1.0
    if alternative <= 0.0:
        return 0.0
    return float(np.clip(1.0 - d / alternative, 0.0, 1.0))


@dataclass(frozen=True, slots=True)
class _Guess:
    ref: int
    cand: int
    distance_mm: float
    confidence: float


def _assign(
    distances: np.ndarray, ref_left: Sequence[int], cand_left: Sequence[int]
) -> list[_Guess]:
    # Imported here: the default comparison (and the CLI's start) never needs scipy.
    from scipy.optimize import linear_sum_assignment

    if not ref_left or not cand_left:
        return []
    sub = distances[np.ix_(ref_left, cand_left)]
    # linear_sum_assignment needs a feasible finite problem: a huge cost stands
    # for "never shared an instant", and such pairs are dropped afterwards.
    finite = np.isfinite(sub)
    big = (float(sub[finite].max()) + 1.0) * 1e6 if finite.any() else 1.0
    rows, columns = linear_sum_assignment(np.where(finite, sub, big))
    guesses = []
    for r, c in zip(rows, columns, strict=True):
        i, j = ref_left[r], cand_left[c]
        if finite[r, c]:
            distance = float(distances[i, j])
            guesses.append(_Guess(i, j, distance, pair_confidence(distances, i, j)))
    return guesses


def _kept(guesses: Sequence[_Guess]) -> tuple[list[_Guess], list[_Guess]]:
    """Split guesses into confident and ambiguous (threshold, then distance outliers)."""
    confident = [g for g in guesses if g.confidence >= CONFIDENCE_THRESHOLD]
    if confident:
        limit = OUTLIER_FACTOR * float(np.median([g.distance_mm for g in confident]))
        confident = [g for g in confident if g.distance_mm <= limit]
    kept = {(g.ref, g.cand) for g in confident}
    return confident, [g for g in guesses if (g.ref, g.cand) not in kept]


# --- the whole ---------------------------------------------------------------------------


def auto_map(
    reference_mm: np.ndarray,
    reference_labels: Sequence[str],
    candidate_mm: np.ndarray,
    candidate_labels: Sequence[str],
    *,
    explicit: Mapping[str, str] | None = None,
) -> MarkerMapping:
    """Pair reference and candidate markers by map, label, name, synonym and trajectory.

    Positions are ``(frames, markers, 3)`` in mm, NaN where missing; the two
    recordings may differ in frames and in markers. ``explicit`` maps reference
    labels to candidate labels (as stored or by match key). Raises
    ``OptionsNotApplicable`` for an explicit entry naming a label a recording
    lacks or pairing one candidate marker twice.
    """
    ref_labels, cand_labels = list(reference_labels), list(candidate_labels)
    ref_keys, cand_keys = match_keys(ref_labels), match_keys(cand_labels)
    ref_left = list(range(len(ref_labels)))
    cand_left = list(range(len(cand_labels)))
    pairs: dict[int, MarkerPair] = {}
    partner: dict[int, int] = {}

    def take(found: Sequence[tuple[int, int]], by: PairedBy) -> None:
        for r, c in found:
            pairs[r] = MarkerPair(ref_labels[r], cand_labels[c], by, 1.0)
            partner[r] = c
            ref_left.remove(r)
            cand_left.remove(c)

    mapped: list[tuple[int, int]] = []
    for ref_label, cand_label in (explicit or {}).items():
        r = _column(ref_labels, ref_keys, ref_label)
        c = _column(cand_labels, cand_keys, cand_label)
        if r is None or c is None:
            role, label = ("reference", ref_label) if r is None else ("candidate", cand_label)
            raise OptionsNotApplicable(f"markers.map names {label!r}, which the {role} lacks")
        if c in (m for _, m in mapped) or r in (m for m, _ in mapped):
            raise OptionsNotApplicable(f"markers.map pairs {cand_label!r} or {ref_label!r} twice")
        mapped.append((r, c))
    take(mapped, "map")
    take(_pair_by_key(ref_keys, cand_keys, ref_left, cand_left), "label")
    ref_names = [normalised_name(label) for label in ref_labels]
    cand_names = [normalised_name(label) for label in cand_labels]
    take(_pair_by_key(ref_names, cand_names, ref_left, cand_left), "name")
    ref_marks = [landmark_of(label) for label in ref_labels]
    cand_marks = [landmark_of(label) for label in cand_labels]
    take(_pair_by_key(ref_marks, cand_marks, ref_left, cand_left), "synonym")

    warnings: list[str] = []
    ambiguous: list[MarkerPair] = []
    alignment: RigidTransform | None = None
    warp = TimeWarp()
    if ref_left and cand_left:
        ref_mm = np.asarray(reference_mm, dtype=np.float64)
        cand_mm = np.asarray(candidate_mm, dtype=np.float64)
        if ref_mm.shape[0] < 2 or cand_mm.shape[0] < 2:
            raise OptionsNotApplicable(
                "markers.auto_map needs at least 2 frames in each recording to pair "
                "markers by trajectory"
            )
        ref = _sample(ref_mm, _instants())
        named = list(partner.items())
        anchors = named
        confident: list[_Guess] = []
        doubtful: list[_Guess] = []
        previous: set[tuple[int, int]] | None = None
        for _ in range(REFIT_ROUNDS):
            common = _best_fit(ref, cand_mm, anchors) if len(anchors) >= 3 else None
            if common is None:
                common = _unpaired_start(ref, cand_mm, ref_left, cand_left)
            alignment, warp = common.fit, common.warp
            distances = trajectory_distances_mm(common.reference, common.candidate)
            confident, doubtful = _kept(_assign(distances, ref_left, cand_left))
            now = {(g.ref, g.cand) for g in confident}
            if now == previous:
                break
            previous = now
            anchors = named + sorted(now)
        for g in confident:
            pairs[g.ref] = MarkerPair(
                ref_labels[g.ref], cand_labels[g.cand], "trajectory", g.confidence, g.distance_mm
            )
            partner[g.ref] = g.cand
        for g in doubtful:
            guess = MarkerPair(
                ref_labels[g.ref], cand_labels[g.cand], "trajectory", g.confidence, g.distance_mm
            )
            ambiguous.append(guess)
            warnings.append(
                f"markers.auto_map left out {guess.reference!r} -> {guess.candidate!r}: "
                f"confidence {guess.confidence:.2f} (threshold {CONFIDENCE_THRESHOLD}), "
                f"{guess.distance_mm:.0f} mm apart; add it to markers.map if it is right"
            )
    used = set(partner.values())
    return MarkerMapping(
        pairs=tuple(pairs[r] for r in sorted(pairs)),
        ambiguous=tuple(ambiguous),
        unpaired_reference=tuple(label for r, label in enumerate(ref_labels) if r not in pairs),
        unpaired_candidate=tuple(label for c, label in enumerate(cand_labels) if c not in used),
        warnings=tuple(warnings),
        alignment=alignment,
        time_warp=warp,
    )


def auto_map_recordings(
    reference: Recording, candidate: Recording, explicit: Mapping[str, str] | None = None
) -> MarkerMapping:
    """``auto_map`` of two ``Recording``s."""
    return auto_map(
        reference.positions_mm,
        reference.labels,
        candidate.positions_mm,
        candidate.labels,
        explicit=explicit,
    )
