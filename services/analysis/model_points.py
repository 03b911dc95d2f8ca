"""Points that are model output, not markers: segment frames and the centre of mass.

Vicon's Plug-in Gait (and models built like it: pyCGM2's CGM 2.x, lab-made
ones) writes each segment's coordinate frame into POINT as four points named
``XXXO`` (origin), ``XXXA`` (anterior), ``XXXL`` (lateral) and ``XXXP``
(proximal): ``PELO PELA PELL PELP``, ``LFEO ...``, ``RTOP``. Nothing in the
file marks them as model output (unlike ANGLES or FORCES), so they would be
compared as markers, and being computed they rank as the least similar.

A **segment frame** here is four points that

* are named a common stem followed by ``O``, ``A``, ``L`` and ``P`` (last
  letter in any case, one point each, same subject prefix), and
* look like a frame: the arms ``O->A``, ``O->L``, ``O->P`` are at right
  angles (the median over frames of each ``|cos|`` between two arms is at most
  ``PERPENDICULAR_COS``, 0.17, i.e. within about 10 degrees), and the four
  points keep one shape over the trial (each of the six mutual distances
  divided by their mean in that frame varies by at most ``SHAPE_SPREAD``,
  0.12, between its 5th and 95th percentile over frames). Scale may change:
  Plug-in Gait sets the arms to the segment's length, which it recomputes
  every frame (femur and tibia frames grow and shrink by up to 30 % in the
  corpus), and the arms are not always of equal length (CGM 2.x). Frames
  where any of the four is missing are not used; with none, the geometry
  cannot be checked and the four stay markers.

A real four-marker cluster fails on the angles (corpus thigh and shank
clusters: median ``|cos|`` 0.74-0.86). The loose limits admit the oldest
Plug-in Gait foot frames in the corpus (``LFO`` of sample04, sample09 and
gait-pig: arms at 84-94 degrees, shape varying by 9 %).

A **centre-of-mass point** is named so, with or without separators, case or
a subject prefix: ``CentreOfMass``, ``CenterOfMass``, ``CentreOfGravity``,
``COM``, ``CoG``, and their floor projections (``CentreOfMassFloor``,
``COM_floor``, ``COMProjection``). It has no geometry of its own to check.
"""

from __future__ import annotations

import dataclasses
import functools
import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from services.c3d.labels import strip_prefix
from services.c3d.recording import Recording

ModelPointKind = Literal["segment_frame", "centre_of_mass"]

PERPENDICULAR_COS = 0.17
SHAPE_SPREAD = 0.12
_FRAME_LETTERS = "oalp"  # origin, anterior, lateral, proximal
_SEPARATORS = re.compile(r"[\s_.\-]+")
_CENTRE_OF_MASS = re.compile(
    r"^(?:(?:centre|center)of(?:mass|gravity)|com|cog|bodycom|wholebodycom)"
    r"(?:floor|ground|proj|projection)?$"
)


@dataclass(frozen=True, slots=True)
class ModelPoint:
    label: str  # as stored
    column: int  # axis 1 of the positions it was found in
    kind: ModelPointKind
    group: str  # the segment frame's stem ("PEL"), or the label for a centre of mass


def frame_candidates(labels: Sequence[str]) -> dict[str, tuple[int, int, int, int]]:
    """Stem -> columns of its ``O``, ``A``, ``L``, ``P`` points, by name alone.

    The stem is returned as the origin's label without its last letter (subject
    prefix kept). Only stems with exactly one point for each letter count.
    """
    groups: dict[tuple[str, str], dict[str, list[int]]] = {}
    for column, label in enumerate(labels):
        prefix, bare = strip_prefix(label.strip())
        if len(bare) < 2 or bare[-1].casefold() not in _FRAME_LETTERS:
            continue
        key = (prefix.casefold(), bare[:-1].casefold())
        groups.setdefault(key, {}).setdefault(bare[-1].casefold(), []).append(column)
    found: dict[str, tuple[int, int, int, int]] = {}
    for letters in groups.values():
        if all(len(letters.get(letter, ())) == 1 for letter in _FRAME_LETTERS):
            o, a, lat, p = (letters[letter][0] for letter in _FRAME_LETTERS)
            found[labels[o].strip()[:-1]] = (o, a, lat, p)
    return found


def is_centre_of_mass(label: str) -> bool:
    bare = strip_prefix(label.strip())[1].casefold()
    return bool(_CENTRE_OF_MASS.match(_SEPARATORS.sub("", bare)))


def looks_like_a_frame(points_mm: np.ndarray) -> bool:
    """Whether ``(frames, 4, 3)`` points O, A, L, P have right-angled arms and a fixed shape.

    See the module docstring for the two tests and their limits.
    """
    present = np.isfinite(points_mm).all(axis=(1, 2))
    q = points_mm[present]
    if q.shape[0] == 0:
        return False
    arms = q[:, 1:] - q[:, :1]  # (frames, 3, 3): O->A, O->L, O->P
    lengths = np.linalg.norm(arms, axis=2)
    if not (lengths > 1e-3).all():
        return False
    unit = arms / lengths[:, :, None]
    for a, b in itertools.combinations(range(3), 2):
        cosine = np.abs((unit[:, a] * unit[:, b]).sum(axis=1))
        if float(np.median(cosine)) > PERPENDICULAR_COS:
            return False
    distances = np.stack(
        [np.linalg.norm(q[:, a] - q[:, b], axis=1) for a, b in itertools.combinations(range(4), 2)],
        axis=1,
    )
    shape = distances / distances.mean(axis=1, keepdims=True)
    spread = np.percentile(shape, 95.0, axis=0) - np.percentile(shape, 5.0, axis=0)
    return bool((spread <= SHAPE_SPREAD).all())


def find_model_points(positions_mm: np.ndarray, labels: Sequence[str]) -> tuple[ModelPoint, ...]:
    """The segment-frame and centre-of-mass points among ``labels``, in column order.

    ``positions_mm``: ``(frames, markers, 3)``, NaN where missing, one column per
    label. Positions are read only for the named frame candidates.
    """
    positions = np.asarray(positions_mm, dtype=np.float64)
    if positions.ndim != 3 or positions.shape[1] != len(labels) or positions.shape[2] != 3:
        raise ValueError(
            f"positions must be (frames, {len(labels)}, 3) for {len(labels)} labels, "
            f"not {positions.shape}"
        )
    frames, centres = _named(tuple(labels))
    found: list[ModelPoint] = []
    for stem, columns in frames:
        if looks_like_a_frame(positions[:, list(columns)]):
            found.extend(ModelPoint(labels[c], c, "segment_frame", stem) for c in columns)
    taken = {p.column for p in found}
    found.extend(
        ModelPoint(labels[c], c, "centre_of_mass", labels[c]) for c in centres if c not in taken
    )
    return tuple(sorted(found, key=lambda p: p.column))


# A service compares the same few marker sets over and over: what the names alone
# say is worked out once per label tuple (two regular expressions per label otherwise).
@functools.lru_cache(maxsize=256)
def _named(
    labels: tuple[str, ...],
) -> tuple[tuple[tuple[str, tuple[int, int, int, int]], ...], tuple[int, ...]]:
    """The frame candidates by name (stem, columns) and the centre-of-mass columns."""
    frames = tuple(frame_candidates(labels).items())
    centres = tuple(c for c, label in enumerate(labels) if is_centre_of_mass(label))
    return frames, centres


def without_model_points(recording: Recording) -> tuple[Recording, tuple[ModelPoint, ...]]:
    """The recording without its model points, and the points taken out.

    Match keys of the markers kept are unchanged (they were made unique among
    all points, and pairing across files must not shift because a point left).
    """
    points = find_model_points(recording.positions_mm, recording.labels)
    if not points:
        return recording, ()
    dropped = {p.column for p in points}
    keep = [c for c in range(recording.markers) if c not in dropped]
    kept = dataclasses.replace(
        recording,
        positions_mm=np.ascontiguousarray(recording.positions_mm[:, keep]),
        labels=tuple(recording.labels[c] for c in keep),
        match_keys=tuple(recording.match_keys[c] for c in keep),
    )
    return kept, points
