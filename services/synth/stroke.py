"""When each body part moves during a rowing stroke.

A stroke starts at the catch. On the drive (by default a third of the stroke,
the usual 1:2 drive:recovery ratio at moderate rates; ``drive_fraction`` sets
it, as the ratio rises with the stroke rate) the legs push first, the trunk
swings back as the legs finish, and the arms pull last. The recovery undoes it
in reverse: arms out, trunk forward, then the seat slides up to the next catch.
Each part's progress runs 0 (catch) -> 1 (finish) -> 0, along a smootherstep so
velocities are continuous. The windows overlap, as in real rowing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from services.synth.body import Rower

DRIVE_FRACTION = 1.0 / 3.0
# Drive shares the model supports: outside them a phase would be too short for
# the overlapping windows below to stay plausible.
DRIVE_FRACTION_RANGE = (0.2, 0.6)

# (start, end) of each part's movement, as fractions of the drive / recovery.
DRIVE_LEGS = (0.0, 0.7)
DRIVE_TRUNK = (0.15, 0.85)
DRIVE_ARMS = (0.45, 1.0)
RECOVERY_ARMS = (0.0, 0.3)
RECOVERY_TRUNK = (0.15, 0.45)
RECOVERY_LEGS = (0.35, 1.0)


@dataclass(frozen=True, slots=True)
class StrokePlan:
    """Per-stroke timing and posture targets.

    Stroke ``k`` drives from catch ``k`` to finish ``k`` and recovers to catch
    ``k + 1``, so catch arrays have one more entry than there are strokes.
    """

    starts_s: np.ndarray  # (strokes,)
    periods_s: np.ndarray  # (strokes,)
    catch_reach_mm: np.ndarray  # (strokes + 1,) horizontal hip-ankle distance
    catch_trunk_deg: np.ndarray  # (strokes + 1,)
    finish_trunk_deg: np.ndarray  # (strokes,)
    finish_arm_mm: np.ndarray  # (strokes,) shoulder-wrist distance at the finish

    @property
    def duration_s(self) -> float:
        return float(self.starts_s[-1] + self.periods_s[-1])


@dataclass(frozen=True, slots=True)
class Phases:
    """Everything the pose needs, one value per sample time, shape ``(frames,)``."""

    legs: np.ndarray  # 0 at the catch, 1 legs down
    trunk: np.ndarray  # 0 catch angle, 1 finish angle
    arms: np.ndarray  # 0 straight, 1 bent
    catch_reach_mm: np.ndarray
    catch_trunk_deg: np.ndarray
    finish_trunk_deg: np.ndarray
    finish_arm_mm: np.ndarray
    handle_lift_mm: np.ndarray  # the oval: above the mean height on the drive


def plan_strokes(
    *,
    rower: Rower,
    strokes: int,
    stroke_rate_spm: float,
    variability: float,
    rng: np.random.Generator,
) -> StrokePlan:
    """Draw each stroke's period and posture, scaled by ``1 + variability * N(0, 1)``."""

    def vary(nominal: float, n: int) -> np.ndarray:
        # Clipped at 3 SD so a rare draw cannot make the chain impossible.
        factors = 1.0 + variability * np.clip(rng.standard_normal(n), -3.0, 3.0)
        return nominal * factors

    periods = vary(60.0 / stroke_rate_spm, strokes)
    starts = np.concatenate(([0.0], np.cumsum(periods)[:-1]))
    return StrokePlan(
        starts_s=starts,
        periods_s=periods,
        catch_reach_mm=vary(rower.catch_reach_mm, strokes + 1),
        catch_trunk_deg=vary(rower.catch_trunk_deg, strokes + 1),
        finish_trunk_deg=vary(rower.finish_trunk_deg, strokes),
        finish_arm_mm=vary(rower.finish_arm_mm, strokes),
    )


def _smootherstep(x: np.ndarray, window: tuple[float, float]) -> np.ndarray:
    """``6s^5 - 15s^4 + 10s^3`` with ``s`` = ``x`` rescaled from ``window`` to [0, 1]."""
    start, end = window
    s = np.clip((x - start) / (end - start), 0.0, 1.0)
    return s * s * s * (s * (6.0 * s - 15.0) + 10.0)


def phases_at(
    t_s: np.ndarray,
    *,
    plan: StrokePlan,
    rower: Rower,
    arms_delay: float = 0.0,
    drive_fraction: float = DRIVE_FRACTION,
) -> Phases:
    """Progress of each body part at times ``t_s`` (s from the first catch).

    Before the first catch and after the last recovery the rower holds the catch.
    ``arms_delay`` moves the start of the arm pull later in the drive (negative:
    earlier, the "breaking the arms" fault), as a fraction of the drive.
    ``drive_fraction`` is the drive's share of each stroke's period.
    """
    strokes = len(plan.starts_s)
    t = np.clip(t_s, 0.0, plan.duration_s)
    k = np.clip(np.searchsorted(plan.starts_s, t, side="right") - 1, 0, strokes - 1)
    period = plan.periods_s[k]
    drive_s = drive_fraction * period
    into = t - plan.starts_s[k]
    on_drive = into < drive_s
    u = np.where(on_drive, into / drive_s, 0.0)
    v = np.where(on_drive, 0.0, (into - drive_s) / (period - drive_s))

    drive_arms = (DRIVE_ARMS[0] + arms_delay, DRIVE_ARMS[1])

    def progress(drive: tuple[float, float], recovery: tuple[float, float]) -> np.ndarray:
        return np.where(on_drive, _smootherstep(u, drive), 1.0 - _smootherstep(v, recovery))

    # The catch this part of the stroke moves from (drive) or towards (recovery).
    catch = np.where(on_drive, k, k + 1)
    lift = np.where(on_drive, np.sin(np.pi * u), -np.sin(np.pi * v)) * rower.oval_mm
    return Phases(
        legs=progress(DRIVE_LEGS, RECOVERY_LEGS),
        trunk=progress(DRIVE_TRUNK, RECOVERY_TRUNK),
        arms=progress(drive_arms, RECOVERY_ARMS),
        catch_reach_mm=plan.catch_reach_mm[catch],
        catch_trunk_deg=plan.catch_trunk_deg[catch],
        finish_trunk_deg=plan.finish_trunk_deg[k],
        finish_arm_mm=plan.finish_arm_mm[k],
        handle_lift_mm=lift,
    )
