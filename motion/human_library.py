"""Built-in human motions: keyframes on a human skeleton, authored here, run through the pipeline.

A 1.70 m stick skeleton with CMU joint names (so ``assets/skeletons.toml``'s ``cmu`` table
applies) is posed by joint angles at keyframes (minimum-jerk blends between them). The
pelvis height and drift are solved so that the lowest point of the stance foot stays on
the floor, then the clip goes through ``motion.pipeline.process`` like any mocap file:
physics filter, retargeting, contact masks, correction, transitions. Regenerate with
``python -m motion builtins``; the results are the ``human_*`` files in ``assets/motions``.

Angle conventions (world: x forward, y left, z up; rest pose standing, arms down):
hips/shoulders ``pitch`` about y (negative lifts the limb forward), ``roll`` about x
(positive moves a left limb outwards; mirrored for the right), knees and elbows ``bend``
(positive flexes), ``waist_yaw`` / ``waist_pitch`` for the trunk.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from motion.human import HumanMotion
from robot.config import GRAVITY

FPS = 50.0

# joint: (parent, offset from the parent in the rest pose [m])
SKELETON = {
    "Hips": (None, (0.0, 0.0, 0.0)),
    "LeftHip": ("Hips", (0.0, 0.09, -0.07)),
    "LeftKnee": ("LeftHip", (0.0, 0.0, -0.42)),
    "LeftAnkle": ("LeftKnee", (0.0, 0.0, -0.41)),
    "LeftToe": ("LeftAnkle", (0.14, 0.0, -0.06)),
    "RightHip": ("Hips", (0.0, -0.09, -0.07)),
    "RightKnee": ("RightHip", (0.0, 0.0, -0.42)),
    "RightAnkle": ("RightKnee", (0.0, 0.0, -0.41)),
    "RightToe": ("RightAnkle", (0.14, 0.0, -0.06)),
    "Chest": ("Hips", (0.0, 0.0, 0.25)),
    "Neck": ("Chest", (0.0, 0.0, 0.25)),
    "Head": ("Neck", (0.0, 0.0, 0.12)),
    "LeftShoulder": ("Chest", (0.0, 0.18, 0.2)),
    "LeftElbow": ("LeftShoulder", (0.0, 0.0, -0.29)),
    "LeftWrist": ("LeftElbow", (0.0, 0.0, -0.26)),
    "RightShoulder": ("Chest", (0.0, -0.18, 0.2)),
    "RightElbow": ("RightShoulder", (0.0, 0.0, -0.29)),
    "RightWrist": ("RightElbow", (0.0, 0.0, -0.26)),
}
ANKLE_HEIGHT = 0.06  # the toe joint is on the floor when the foot is flat


def _rot(axis: str, angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    if axis == "x":
        return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])
    if axis == "y":
        return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


def _local_rotations(pose: dict[str, float]) -> dict[str, np.ndarray]:
    g = pose.get
    rots = {
        "Hips": _rot("z", g("root_yaw", 0.0)),
        "Chest": _rot("z", g("waist_yaw", 0.0)) @ _rot("y", g("waist_pitch", 0.0)),
    }
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        s = side.lower()
        rots[f"{side}Hip"] = _rot("y", g(f"{s}_hip_pitch", 0.0)) @ _rot("x", sign * g(f"{s}_hip_roll", 0.0))
        rots[f"{side}Knee"] = _rot("y", g(f"{s}_knee", 0.0))
        rots[f"{side}Ankle"] = _rot("y", g(f"{s}_ankle", 0.0)) @ _rot("x", sign * g(f"{s}_ankle_roll", 0.0))
        rots[f"{side}Shoulder"] = _rot("y", g(f"{s}_shoulder_pitch", 0.0)) @ _rot(
            "x", sign * g(f"{s}_shoulder_roll", 0.0)
        )
        rots[f"{side}Elbow"] = _rot("y", -g(f"{s}_elbow", 0.0))
    return rots


def forward_kinematics(pose: dict[str, float]) -> dict[str, np.ndarray]:
    """Joint positions with the pelvis at the origin."""
    local = _local_rotations(pose)
    world_rot, world_pos = {}, {}
    for joint, (parent, offset) in SKELETON.items():
        rot = local.get(joint, np.eye(3))
        if parent is None:
            world_rot[joint], world_pos[joint] = rot, np.zeros(3)
        else:
            world_pos[joint] = world_pos[parent] + world_rot[parent] @ np.array(offset)
            world_rot[joint] = world_rot[parent] @ rot
    return world_pos


@dataclass
class HumanClip:
    name: str
    tier: str
    keys: list[
        tuple[float, dict[str, float], str]
    ]  # (time, pose, stance: "both" | "left" | "right" | "none")


def _blend(keys, fps):
    times = np.array([k[0] for k in keys])
    t = np.arange(int(round(times[-1] * fps)) + 1) / fps
    seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    s = np.clip((t - times[seg]) / (times[seg + 1] - times[seg]), 0.0, 1.0)
    w = s**3 * (10 - 15 * s + 6 * s**2)
    names = sorted({n for k in keys for n in k[1]})
    poses = [
        {n: (1 - wi) * keys[i][1].get(n, 0.0) + wi * keys[i + 1][1].get(n, 0.0) for n in names}
        for i, wi in zip(seg, w, strict=True)
    ]
    stance = [keys[i][2] if wi < 0.5 else keys[i + 1][2] for i, wi in zip(seg, w, strict=True)]
    return poses, stance


def make_human(clip: HumanClip, fps: float = FPS, jump_height: np.ndarray | None = None) -> HumanMotion:
    """Pose every frame, then place the pelvis so the stance foot's toe stays where it landed."""
    poses, stance = _blend(clip.keys, fps)
    names = list(SKELETON)
    frames = np.zeros((len(poses), len(names), 3))
    anchor_world = None
    anchor = None
    pelvis = np.array([0.0, 0.0, 0.0])
    ground_z = 0.0  # pelvis height at the last stance frame, the base of a flight's lift
    for t, (pose, st) in enumerate(zip(poses, stance, strict=True)):
        rel = forward_kinematics(pose)
        feet = {"left": rel["LeftToe"], "right": rel["RightToe"]}
        if st == "none":
            pelvis = pelvis.copy()  # ballistic: keep the previous pelvis, lifted by the authored height
            pelvis[2] = ground_z + (jump_height[t] if jump_height is not None else 0.0)
        else:
            side = "left" if st in ("both", "left") else "right"
            if st == "both":  # stand on the lower foot
                side = "left" if feet["left"][2] <= feet["right"][2] else "right"
            if anchor != side or anchor_world is None:
                anchor_world = pelvis + feet[side] if t else np.array([feet[side][0], feet[side][1], 0.0])
                anchor_world[2] = 0.0
                anchor = side
            pelvis = anchor_world - feet[side]
            ground_z = pelvis[2]
        frames[t] = pelvis + np.array([rel[n] for n in names])
    parents = tuple(-1 if SKELETON[n][0] is None else names.index(SKELETON[n][0]) for n in names)
    return HumanMotion(
        fps=fps,
        joint_names=tuple(names),
        parents=parents,
        positions=frames,
        name=f"human_{clip.name}",
        meta={"tier": clip.tier, "source": "motion.human_library"},
    )


STAND = {"left_hip_pitch": -0.1, "right_hip_pitch": -0.1, "left_knee": 0.2, "right_knee": 0.2,
         "left_ankle": -0.1, "right_ankle": -0.1, "left_elbow": 0.3, "right_elbow": 0.3}  # fmt: skip


def _squat(depth):
    return {**STAND, "left_hip_pitch": -depth, "right_hip_pitch": -depth, "left_knee": 2 * depth,
            "right_knee": 2 * depth, "left_ankle": -depth, "right_ankle": -depth,
            "left_shoulder_pitch": -1.2, "right_shoulder_pitch": -1.2}  # fmt: skip


HORSE = {**_squat(0.6), "left_hip_roll": 0.35, "right_hip_roll": 0.35, "left_shoulder_pitch": -0.4,
         "right_shoulder_pitch": -0.4, "left_elbow": 1.6, "right_elbow": 1.6}  # fmt: skip
GUARD = {
    **STAND,
    "left_shoulder_pitch": -0.5,
    "right_shoulder_pitch": -0.5,
    "left_elbow": 1.7,
    "right_elbow": 1.7,
}


# weight over the left foot: both legs lean (hip roll), the ankles keep the feet flat
SHIFT_LEFT = {
    "left_hip_roll": -0.12,
    "right_hip_roll": 0.12,
    "left_ankle_roll": 0.12,
    "right_ankle_roll": -0.12,
}


def _on_left(pose: dict[str, float], **extra: float) -> dict[str, float]:
    out = {**pose, **SHIFT_LEFT}
    for k, v in extra.items():
        out[k] = out.get(k, 0.0) + v if k in SHIFT_LEFT else v
    return out


def _punch(base, side, twist):
    return {**base, f"{side}_shoulder_pitch": -1.5, f"{side}_elbow": 0.1, "waist_yaw": twist}


CLIPS = [
    HumanClip("squat", "easy", [(0, STAND, "both"), (1.5, _squat(0.7), "both"), (3.0, STAND, "both"), (4.5, _squat(0.7), "both"), (6.0, STAND, "both")]),
    HumanClip("horse_stance_punch", "easy", [(0, STAND, "both"), (1.2, HORSE, "both"), (1.7, _punch(HORSE, "left", -0.3), "both"),
              (2.3, HORSE, "both"), (2.8, _punch(HORSE, "right", 0.3), "both"), (3.4, HORSE, "both"), (4.6, STAND, "both")]),
    HumanClip("jab_cross", "easy", [(0, STAND, "both"), (0.8, GUARD, "both"), (1.1, _punch(GUARD, "left", -0.2), "both"),
              (1.5, GUARD, "both"), (1.8, _punch(GUARD, "right", 0.4), "both"), (2.3, GUARD, "both"), (3.3, STAND, "both")]),
    HumanClip("front_kick", "medium", [(0, STAND, "both"), (1.2, _on_left(GUARD), "both"),
              (1.8, _on_left(GUARD, right_hip_pitch=-1.3, right_knee=1.9, right_hip_roll=-0.12, right_ankle_roll=0.12), "left"),
              (2.1, _on_left(GUARD, right_hip_pitch=-1.5, right_knee=0.2, right_hip_roll=-0.12, right_ankle_roll=0.12, waist_pitch=-0.1), "left"),
              (2.5, _on_left(GUARD, right_hip_pitch=-1.3, right_knee=1.9, right_hip_roll=-0.12, right_ankle_roll=0.12), "left"),
              (3.1, _on_left(GUARD), "both"), (4.1, STAND, "both")]),
    HumanClip("side_kick", "hard", [(0, STAND, "both"), (1.2, _on_left(GUARD), "both"),
              (1.8, _on_left(GUARD, right_hip_pitch=-1.2, right_knee=2.0, right_hip_roll=0.3), "left"),
              (2.1, _on_left(GUARD, right_hip_roll=1.0, right_knee=0.1, right_hip_pitch=-0.2, waist_pitch=0.3), "left"),
              (2.5, _on_left(GUARD, right_hip_pitch=-1.2, right_knee=2.0, right_hip_roll=0.3), "left"),
              (3.1, _on_left(GUARD), "both"), (4.1, STAND, "both")]),
    HumanClip("jump", "hard", [(0, STAND, "both"), (1.0, _squat(0.6), "both"), (1.25, STAND, "both"), (1.3, STAND, "none"),
              (1.6, STAND, "none"), (1.65, STAND, "both"), (1.9, _squat(0.5), "both"), (3.0, STAND, "both")]),
]  # fmt: skip


def jump_profile(clip: HumanClip, fps: float) -> np.ndarray | None:
    """Ballistic pelvis lift for flight frames: a parabola with the flight's duration."""
    flight = [
        (a[0], b[0])
        for a, b in zip(clip.keys, clip.keys[1:], strict=False)
        if a[2] == "none" or b[2] == "none"
    ]
    if not flight:
        return None
    start, end = min(f[0] for f in flight), max(f[1] for f in flight)
    t = np.arange(int(round(clip.keys[-1][0] * fps)) + 1) / fps
    lift = np.where((t > start) & (t < end), 0.5 * GRAVITY * (t - start) * (end - t), 0.0)
    return lift


def human_clips() -> dict[str, HumanMotion]:
    return {c.name: make_human(c, jump_height=jump_profile(c, FPS)) for c in CLIPS}
