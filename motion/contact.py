"""Foot contact masks from foot kinematics.

``pbhc_contact_mask`` is the paper's Eq. 2 (per foot, frame ``t``):
``c_t = 1[||p_{t+1} - p_t||^2 < eps_vel] * 1[p_{t,z} < eps_height]``
with PBHC's defaults eps_vel = 0.002 m^2 (per frame) and eps_height = 0.2 m, on ankle
positions. ``stance_mask`` is a stricter version in physical units (foot speed in m/s,
sole height in m) with short segments cleaned up, for controllers that pin stance feet.
"""

from __future__ import annotations

import numpy as np

MIN_SWING_TIME = 0.2  # [s] a swing shorter than this is a flicker of the mask (hold_short_swings)


def pbhc_contact_mask(foot_pos: np.ndarray, eps_vel: float = 0.002, eps_height: float = 0.2) -> np.ndarray:
    """Eq. 2 of the paper on foot positions (T, F, 3) -> mask (T, F) in {0, 1}.

    The last frame repeats the velocity test of the one before it.
    """
    step = np.diff(foot_pos, axis=0)
    moved = np.concatenate([step, step[-1:]], axis=0) if len(step) else np.zeros_like(foot_pos)
    slow = np.sum(moved**2, axis=-1) < eps_vel
    low = foot_pos[..., 2] < eps_height
    return (slow & low).astype(float)


def _clean(mask: np.ndarray, min_run: int) -> np.ndarray:
    """Fill gaps and drop contact runs shorter than ``min_run`` frames (per column)."""
    out = mask.copy()
    for value in (0, 1):  # first fill short gaps, then drop short contacts
        for col in range(out.shape[1]):
            x = out[:, col]
            t = 0
            while t < len(x):
                if x[t] != value:
                    t += 1
                    continue
                end = t
                while end < len(x) and x[end] == value:
                    end += 1
                if end - t < min_run and t > 0 and end < len(x):
                    x[t:end] = 1 - value
                t = end
    return out


def stance_mask(
    foot_pos: np.ndarray,
    sole_offset: float,
    fps: float,
    max_speed: float = 0.25,
    max_height: float = 0.03,
    min_run: int = 3,
) -> np.ndarray:
    """Feet that stand: horizontal speed below ``max_speed`` [m/s] and sole within
    ``max_height`` [m] of the floor. ``sole_offset`` is the sole's depth below the foot frame."""
    vel = (
        np.gradient(foot_pos[..., :2], 1.0 / fps, axis=0)
        if len(foot_pos) > 1
        else np.zeros_like(foot_pos[..., :2])
    )
    slow = np.linalg.norm(vel, axis=-1) < max_speed
    low = foot_pos[..., 2] - sole_offset < max_height
    return _clean((slow & low).astype(int), min_run).astype(float)


def reference_stance(
    foot_pos: np.ndarray,
    contact_mask: np.ndarray,
    sole_offset: float,
    fps: float,
    max_speed: float,
    max_height: float,
) -> np.ndarray:
    """Where a reference foot really stands (T, feet) bool: its contact mask is not 0 and
    the foot is slow and low (``stance_mask``). Retargeted human clips mark steps and
    shuffles as contact (PBHC's masks hold 0.5 for uncertain frames)."""
    kinematic = stance_mask(foot_pos, sole_offset, fps, max_speed, max_height)
    return (contact_mask > 0.0) & (kinematic > 0.5)


def _runs(flags: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) of every run of True in a 1-D bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], flags.astype(int), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def swing_clearance(stance: np.ndarray, peak: float) -> np.ndarray:
    """The sole height a schedule asks of each swinging foot, (T, feet) [m]: over every run
    of frames a foot is off the floor, a half sine rising to ``peak`` at its middle and
    ending one frame before its lift-off and after its touch-down (0 where the foot stands)."""
    clearance = np.zeros(stance.shape)
    for foot in range(stance.shape[1]):
        for a, b in _runs(~stance[:, foot].astype(bool)):
            k = np.arange(a, b)
            clearance[a:b, foot] = peak * np.sin(np.pi * (k - a + 1) / (b - a + 1))
    return clearance


def flight_acceleration(com_z: np.ndarray, start: int, stop: int, fps: float) -> float:
    """Vertical acceleration [m/s^2] of the best parabola through the CoM heights of frames
    ``start - 1 .. stop`` (the flight and one frame either side): -g in a real flight."""
    t = np.arange(max(start - 1, 0), min(stop + 1, len(com_z)))
    if len(t) < 3:
        return 0.0
    return float(2.0 * np.polyfit(t / fps, com_z[t], 2)[0])


def keep_false_flights_down(
    stance: np.ndarray,
    contact_mask: np.ndarray,
    sole_height: np.ndarray,
    com_z: np.ndarray,
    fps: float,
    free_fall_share: float = 0.5,
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """Frames where no foot stands (``stance`` (T, feet) bool) are a flight only if the
    reference's centre of mass falls through them: a parabola fitted to its height must
    accelerate downwards by at least ``free_fall_share`` g. Anything slower is a retargeting
    artefact (a floating or sliding walk), and a controller or optimiser that takes it as a
    flight makes the robot jump. There the feet the contact mask marks keep standing (in
    the frames it marks them), and in frames it marks none, the foot with the lower sole.
    Returns the schedule and the [start, stop) of the flights it filled."""
    from robot.config import GRAVITY

    out = stance.copy()
    filled = []
    for start, stop in _runs(~stance.any(axis=1)):
        if flight_acceleration(com_z, start, stop, fps) <= -free_fall_share * GRAVITY:
            continue
        marked = contact_mask[start:stop] > 0.0
        lowest = np.argmin(sole_height[start:stop], axis=1)
        none = ~marked.any(axis=1)
        marked[np.flatnonzero(none), lowest[none]] = True
        out[start:stop] = marked
        filled.append((start, stop))
    return out, filled


def hold_short_swings(stance: np.ndarray, min_frames: int) -> tuple[np.ndarray, list[tuple[int, int, int]]]:
    """A foot off the floor for fewer than ``min_frames`` between two stances, while another
    foot stands throughout (``motion.feasibility.single_support_swings``), stays down
    (``stance`` (T, feet) bool). Such a swing is a flicker of the contact mask, not a step:
    taken as one, it lets a foot jump to a new footprint within a few frames, an impulse an
    optimiser can write but no controller can follow. (A short gap with a flight in it is a
    hop and stays.) Returns the schedule and the (foot, start, stop) of the swings held down."""
    from motion.feasibility import single_support_swings

    out = stance.copy()
    held = [(foot, a, b) for foot, a, b in single_support_swings(stance) if b - a < min_frames]
    for foot, a, b in held:
        out[a:b, foot] = True
    return out, held


def clean_stance(
    stance: np.ndarray,
    contact_mask: np.ndarray,
    sole_height: np.ndarray,
    com_z: np.ndarray,
    fps: float,
    keep_flights_down: bool = True,
    min_swing_time: float = MIN_SWING_TIME,
) -> tuple[np.ndarray, list[tuple[int, int]]]:
    """The two cleanings of a kinematic schedule, in order: ``keep_false_flights_down``
    (if ``keep_flights_down``), then ``hold_short_swings`` (``min_swing_time`` [s] > 0).
    Returns the schedule and the flights kept down."""
    kept_down: list[tuple[int, int]] = []
    if keep_flights_down:
        stance, kept_down = keep_false_flights_down(stance, contact_mask, sole_height, com_z, fps)
    if min_swing_time > 0:
        stance, _ = hold_short_swings(stance, int(round(min_swing_time * fps)))
    return stance, kept_down
