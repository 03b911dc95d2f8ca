"""The rower and the ergometer: fixed dimensions of the kinematic model, in mm.

Lab frame: x along the ergometer rail, positive towards the flywheel (the way
the rower faces), y lateral (positive to the rower's left), z up from the lab
floor. The body moves as a chain in the sagittal (x, z) plane; every marker
keeps a fixed lateral offset, so each segment's 3D length is constant.
"""

from __future__ import annotations

from dataclasses import dataclass

# Marker label -> lateral offset y (mm). Left markers are at +y.
MARKERS: dict[str, float] = {
    "HANDLE": 0.0,
    "LWRI": 220.0,
    "RWRI": -220.0,
    "LELB": 240.0,
    "RELB": -240.0,
    "LSHO": 190.0,
    "RSHO": -190.0,
    "LHIP": 160.0,
    "RHIP": -160.0,
    "LKNE": 110.0,
    "RKNE": -110.0,
    "LANK": 110.0,
    "RANK": -110.0,
    "SEAT": 0.0,
}

# Marker pairs joined by a rigid segment of the model (their distance never changes).
SEGMENTS: tuple[tuple[str, str], ...] = (
    ("LANK", "LKNE"),
    ("RANK", "RKNE"),
    ("LKNE", "LHIP"),
    ("RKNE", "RHIP"),
    ("LHIP", "LSHO"),
    ("RHIP", "RSHO"),
    ("LSHO", "LELB"),
    ("RSHO", "RELB"),
    ("LELB", "LWRI"),
    ("RELB", "RWRI"),
    ("LWRI", "HANDLE"),
    ("RWRI", "HANDLE"),
    ("SEAT", "LHIP"),
    ("SEAT", "RHIP"),
)


@dataclass(frozen=True, slots=True)
class Rower:
    """Dimensions of a rower of about 1.80 m on a standard ergometer (mm, degrees)."""

    # Sagittal-plane segment lengths.
    shank_mm: float = 440.0  # ankle -> knee
    thigh_mm: float = 450.0  # knee -> hip
    trunk_mm: float = 520.0  # hip -> shoulder
    upper_arm_mm: float = 310.0  # shoulder -> elbow
    forearm_mm: float = 270.0  # elbow -> wrist
    # The handle marker sits this far ahead of the wrists (flat wrists).
    hand_mm: float = 60.0

    # Ankles are fixed on the foot stretcher.
    ankle_x_mm: float = 2000.0
    ankle_z_mm: float = 560.0
    # Hips ride on the seat at a constant height; the seat marker sits below them.
    hip_z_mm: float = 680.0
    seat_below_hip_mm: float = 80.0
    # Horizontal hip-to-ankle distance: compressed at the catch, legs almost
    # straight (knee ~172 degrees) at the finish. The difference is the seat travel.
    catch_reach_mm: float = 330.0
    finish_reach_mm: float = 880.0

    # Trunk angle from vertical, positive leaning forward towards the feet.
    catch_trunk_deg: float = 33.0
    finish_trunk_deg: float = -28.0

    # Shoulder-to-wrist distance: arms almost straight, and bent at the finish.
    straight_arm_fraction: float = 0.985
    finish_arm_mm: float = 230.0

    # Handle height, and the half-height of its oval (higher on the drive).
    handle_z_mm: float = 1000.0
    oval_mm: float = 20.0

    @property
    def straight_arm_mm(self) -> float:
        return self.straight_arm_fraction * (self.upper_arm_mm + self.forearm_mm)
