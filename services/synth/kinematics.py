"""Marker positions from stroke phases: a planar chain, foot stretcher to handle."""

from __future__ import annotations

import numpy as np

from services.synth.body import MARKERS, Rower
from services.synth.stroke import Phases


def _elbow_or_knee(
    proximal: np.ndarray, distal: np.ndarray, proximal_len: float, distal_len: float, *, up: bool
) -> np.ndarray:
    """The middle joint of a two-link chain in the (x, z) plane, shape ``(frames, 2)``.

    Intersection of the circles of radius ``proximal_len`` around ``proximal``
    and ``distal_len`` around ``distal``; ``up`` picks the solution above the
    line joining them (knees), otherwise the one below it (elbows).
    """
    delta = distal - proximal
    d = np.linalg.norm(delta, axis=1, keepdims=True)
    along = (proximal_len**2 - distal_len**2 + d**2) / (2.0 * d)
    # Guard the square root against rounding when the chain is fully stretched.
    across = np.sqrt(np.maximum(proximal_len**2 - along**2, 0.0))
    unit = delta / d
    normal = np.stack([-unit[:, 1], unit[:, 0]], axis=1)
    normal *= np.where(normal[:, 1:2] >= 0.0, 1.0, -1.0) * (1.0 if up else -1.0)
    return np.asarray(proximal + along * unit + across * normal)


def pose(phases: Phases, rower: Rower) -> tuple[np.ndarray, tuple[str, ...]]:
    """Positions ``(frames, markers, 3)`` in mm and their labels, in ``MARKERS`` order."""
    frames = phases.legs.shape[0]
    ankle = np.tile([rower.ankle_x_mm, rower.ankle_z_mm], (frames, 1))

    reach = phases.catch_reach_mm + phases.legs * (rower.finish_reach_mm - phases.catch_reach_mm)
    hip = np.stack([rower.ankle_x_mm - reach, np.full(frames, rower.hip_z_mm)], axis=1)
    knee = _elbow_or_knee(ankle, hip, rower.shank_mm, rower.thigh_mm, up=True)

    trunk_deg = phases.catch_trunk_deg + phases.trunk * (
        phases.finish_trunk_deg - phases.catch_trunk_deg
    )
    trunk = np.radians(trunk_deg)
    shoulder = hip + rower.trunk_mm * np.stack([np.sin(trunk), np.cos(trunk)], axis=1)

    straight = rower.straight_arm_mm
    arm = straight + phases.arms * (phases.finish_arm_mm - straight)
    wrist_z = rower.handle_z_mm + phases.handle_lift_mm
    drop = shoulder[:, 1] - wrist_z
    # The handle height is prescribed, so a very bent arm under a tall trunk
    # (possible with stroke-to-stroke variability) could not reach down to it:
    # bend that arm a little less instead.
    arm = np.maximum(arm, np.abs(drop) + 20.0)
    wrist = np.stack([shoulder[:, 0] + np.sqrt(arm**2 - drop**2), wrist_z], axis=1)
    elbow = _elbow_or_knee(shoulder, wrist, rower.upper_arm_mm, rower.forearm_mm, up=False)
    handle = wrist + np.array([rower.hand_mm, 0.0])
    seat = hip - np.array([0.0, rower.seat_below_hip_mm])

    sagittal = {
        "HANDLE": handle,
        "WRI": wrist,
        "ELB": elbow,
        "SHO": shoulder,
        "HIP": hip,
        "KNE": knee,
        "ANK": ankle,
        "SEAT": seat,
    }
    labels = tuple(MARKERS)
    positions = np.empty((frames, len(labels), 3))
    for column, label in enumerate(labels):
        xz = sagittal[label] if label in sagittal else sagittal[label[1:]]
        positions[:, column, 0] = xz[:, 0]
        positions[:, column, 1] = MARKERS[label]
        positions[:, column, 2] = xz[:, 1]
    return positions, labels
