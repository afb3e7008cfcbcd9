"""BVH mocap files -> :class:`motion.human.HumanMotion` (global, Z-up, metres).

A small self-contained parser (numpy + scipy). The maintained ``bvhio`` package was tried
first and rejected: it loops forever on a truncated file or a file without a MOTION section,
silently skips unknown channel names (shifting every later value), does not check the
number of values per frame line or NaNs, and its errors do not name the file. Checking all
that first is most of a parser; the forward kinematics is a few vectorised lines.

Conventions handled:

* Any order and subset of ``Xrotation`` / ``Yrotation`` / ``Zrotation``: the local rotation
  is the *intrinsic* product in channel order, e.g. ``Zrotation Xrotation Yrotation`` gives
  ``R = Rz @ Rx @ Ry`` (angles in degrees). Channel names are matched case-insensitively.
* Position channels on any joint (CMU: root only; LAFAN1: every joint). A position channel
  *replaces* that component of the joint's OFFSET (LAFAN1 writes the offset values there);
  components without a channel keep the OFFSET value.
* ``End Site`` blocks are not joints by default (``end_sites=False``); they are kept in
  ``meta["end_sites"]`` as ``{"<parent>_end": {"parent": ..., "offset": [x, y, z]}}`` with
  the offset in metres in the parent's (axis-converted) frame, so the site is at
  ``p[parent] + R[parent] @ offset``. With ``end_sites=True`` each becomes a leaf joint
  named ``<parent>_end`` whose rotation is its parent's.
* Several ``ROOT`` blocks: each is a root (parent -1).

Joint transforms: ``R_global[j] = R_global[parent] @ R_local[j]`` and
``p_global[j] = p_global[parent] + R_global[parent] @ t_local[j]``.

Up axis: with ``up="y"`` a Y-up vector (x, y, z) becomes (z, x, y) in the Z-up world (a
cyclic permutation ``P``, so right-handed stays right-handed); rotations become
``P @ R @ P.T``. ``up="z"`` leaves the axes alone.

Units: ``scale`` multiplies all positions. With ``scale=None`` the standing height of the
first frames in file units (:meth:`HumanMotion.height`, end sites included) decides: above
3.0 it is taken as centimetres (scale 0.01), otherwise metres (scale 1.0). The choice is
recorded in ``meta["scale"]`` / ``meta["scale_source"]``.

Every problem raises :class:`motion.format.MotionValidationError` naming the file and, where
it applies, the line, joint and frame.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from motion.format import MotionValidationError
from motion.human import HumanMotion
from motion.io.bvh.hierarchy import (
    _FRAME_TIME_RE,
    _FRAMES_RE,
    _POSITION_CHANNELS,
    _ROTATION_CHANNELS,
    _find_section,
    _Node,
    _parse_hierarchy,
    _Tokens,
)

__all__ = ["Y_UP_TO_Z_UP", "read_bvh"]

# (x, y, z) Y-up  ->  (z, x, y) Z-up.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

CM_HEIGHT_THRESHOLD = 3.0  # file-unit standing height above which the file is taken as cm


def _parse_motion(path: Path, lines: list[str], motion_line: int, n_channels: int, nodes: list[_Node]):
    """Frame count, frame time and the (T, C) channel values after the MOTION line."""

    def error(line: int, message: str) -> MotionValidationError:
        return MotionValidationError(f"{path}: line {line}: {message}")

    body = [(i, lines[i]) for i in range(motion_line + 1, len(lines)) if lines[i].strip()]
    if len(body) < 1 or not _FRAMES_RE.match(body[0][1]):
        line = body[0][0] + 1 if body else motion_line + 1
        raise error(line, "expected 'Frames: <count>' after MOTION")
    count_text = _FRAMES_RE.match(body[0][1]).group(1)
    try:
        n_frames = int(count_text)
    except ValueError:
        raise error(body[0][0] + 1, f"frame count is not an integer: {count_text!r}") from None
    if n_frames <= 0:
        raise MotionValidationError(f"{path}: line {body[0][0] + 1}: zero frames (Frames: {n_frames})")
    if len(body) < 2 or not _FRAME_TIME_RE.match(body[1][1]):
        line = body[1][0] + 1 if len(body) > 1 else body[0][0] + 1
        raise error(line, "expected 'Frame Time: <seconds>' after 'Frames:'")
    time_text = _FRAME_TIME_RE.match(body[1][1]).group(1)
    try:
        frame_time = float(time_text)
    except ValueError:
        frame_time = float("nan")
    frame_time_line = body[1][0] + 1

    data = body[2:]
    if len(data) != n_frames:
        what = "truncated?" if len(data) < n_frames else "extra lines after the last frame?"
        raise MotionValidationError(
            f"{path}: header says Frames: {n_frames} but the file has {len(data)} frame lines ({what})"
        )
    rows = [text.split() for _, text in data]
    for k, row in enumerate(rows):
        if len(row) != n_channels:
            raise error(
                data[k][0] + 1,
                f"frame {k}: expected {n_channels} values (one per channel), got {len(row)}",
            )
    try:
        values = np.array(rows, dtype=float).reshape(n_frames, n_channels)
    except ValueError:
        for k, row in enumerate(rows):
            for c, tok in enumerate(row):
                try:
                    float(tok)
                except ValueError:
                    raise error(
                        data[k][0] + 1,
                        f"frame {k}: value {tok!r} ({_channel_name(nodes, c)}) is not a number",
                    ) from None
        raise
    bad = ~np.isfinite(values)
    if bad.any():
        k = int(np.argmax(bad.any(axis=1)))
        c = int(np.argmax(bad[k]))
        raise error(data[k][0] + 1, f"frame {k}: non-finite value {rows[k][c]!r} ({_channel_name(nodes, c)})")
    return values, frame_time, frame_time_line


def _channel_name(nodes: list[_Node], index: int) -> str:
    for node in nodes:
        if node.first_channel <= index < node.first_channel + len(node.channels):
            return f"joint {node.name!r} channel {node.channels[index - node.first_channel]}"
    return f"channel {index}"


def _fps_from_frame_time(frame_time: float) -> float:
    """1 / frame_time, snapped to a whole number when the file just rounded it (0.008333 -> 120)."""
    fps = 1.0 / frame_time
    whole = round(fps)
    if whole > 0 and abs(whole * frame_time - 1.0) < 1e-4:
        return float(whole)
    return fps


def _forward_kinematics(nodes: list[_Node], values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Global (T, J, 3) positions and (T, J, 3, 3) rotations in the file's axes and units."""
    n_frames = len(values)
    n_joints = len(nodes)
    positions = np.empty((n_frames, n_joints, 3))
    rotations = np.empty((n_frames, n_joints, 3, 3))
    for j, node in enumerate(nodes):
        local_t = np.broadcast_to(node.offset, (n_frames, 3)).copy()
        axes, cols = [], []
        for k, channel in enumerate(node.channels):
            key = channel.lower()
            col = node.first_channel + k
            if key in _POSITION_CHANNELS:
                local_t[:, _POSITION_CHANNELS[key]] = values[:, col]
            else:
                axes.append(_ROTATION_CHANNELS[key])
                cols.append(col)
        if axes:
            # upper-case sequence = intrinsic rotations: R = R_axis0 @ R_axis1 @ R_axis2
            local_r = Rotation.from_euler("".join(axes), values[:, cols], degrees=True).as_matrix()
        else:
            local_r = np.broadcast_to(np.eye(3), (n_frames, 3, 3))
        if node.parent < 0:
            positions[:, j] = local_t
            rotations[:, j] = local_r
        else:
            parent_r = rotations[:, node.parent]
            positions[:, j] = positions[:, node.parent] + np.einsum("tab,tb->ta", parent_r, local_t)
            rotations[:, j] = parent_r @ local_r
    return positions, rotations


def read_bvh(
    path: str | Path,
    scale: float | None = None,
    up: str = "y",
    fps: float | None = None,
    required_joints: tuple[str, ...] | list[str] = (),
    end_sites: bool = False,
) -> HumanMotion:
    """Read a BVH file as a global, Z-up, metre-scale :class:`HumanMotion`.

    scale: multiplies positions (None: auto-detect cm vs m from the standing height).
    up: the file's up axis, ``"y"`` (CMU, LAFAN1, most BVH) or ``"z"``.
    fps: overrides the file's ``Frame Time``.
    required_joints: joint names that must exist; missing ones raise, listing the file's joints.
    end_sites: include ``End Site`` blocks as leaf joints named ``<parent>_end``.
    """
    path = Path(path)
    up_key = str(up).lower()
    if up_key not in ("y", "z"):
        raise ValueError(f"up must be 'y' or 'z', got {up!r}")
    if scale is not None and (not np.isfinite(scale) or scale <= 0):
        raise ValueError(f"scale must be a finite number > 0, got {scale}")
    if fps is not None and (not np.isfinite(fps) or fps <= 0):
        raise ValueError(f"fps must be a finite number > 0, got {fps}")

    text = path.read_text(encoding="utf-8-sig", errors="replace")
    lines = text.splitlines()
    first = next((i for i, line in enumerate(lines) if line.strip()), None)
    if first is None:
        raise MotionValidationError(f"{path}: empty file (missing HIERARCHY section)")
    if lines[first].split()[0].upper() != "HIERARCHY":
        where = _find_section(lines, "HIERARCHY")
        detail = f"found at line {where + 1}, expected first" if where is not None else "not found"
        raise MotionValidationError(
            f"{path}: missing HIERARCHY section ({detail}; line {first + 1} is {lines[first].strip()[:40]!r})"
        )
    motion_line = _find_section(lines, "MOTION", first + 1)
    if motion_line is None:
        raise MotionValidationError(f"{path}: missing MOTION section (no 'MOTION' line after HIERARCHY)")
    if len(lines[first].split()) > 1:
        raise MotionValidationError(f"{path}: line {first + 1}: 'HIERARCHY' must stand alone on its line")

    nodes = _parse_hierarchy(_Tokens(path, lines, first + 1, motion_line))
    joint_names = [n.name for n in nodes if not n.is_end_site]
    wanted = [n.name for n in nodes] if end_sites else joint_names
    missing = [name for name in required_joints if name not in wanted]
    if missing:
        raise MotionValidationError(
            f"{path}: required joint(s) missing: {', '.join(missing)}; the file has: {', '.join(wanted)}"
        )
    n_channels = sum(len(n.channels) for n in nodes)
    values, frame_time, frame_time_line = _parse_motion(path, lines, motion_line, n_channels, nodes)
    if fps is None:
        if not np.isfinite(frame_time) or frame_time <= 0:
            raise MotionValidationError(
                f"{path}: line {frame_time_line}: Frame Time must be a number > 0, got {frame_time} "
                "(pass fps= to override)"
            )
        fps = _fps_from_frame_time(frame_time)

    positions, rotations = _forward_kinematics(nodes, values)
    axes = Y_UP_TO_Z_UP if up_key == "y" else np.eye(3)
    if up_key == "y":
        positions = positions @ axes.T
        rotations = axes @ rotations @ axes.T

    full = HumanMotion(
        fps=float(fps),
        joint_names=tuple(n.name for n in nodes),
        parents=tuple(n.parent for n in nodes),
        positions=positions,
        rotations=rotations,
        name=path.stem,
    )
    height_file_units = full.height()
    if scale is None:
        scale_source = "auto"
        scale = 0.01 if height_file_units > CM_HEIGHT_THRESHOLD else 1.0
    else:
        scale_source = "given"
    positions = positions * scale

    if end_sites:
        keep = list(range(len(nodes)))
    else:
        keep = [j for j, n in enumerate(nodes) if not n.is_end_site]
    new_index = {old: new for new, old in enumerate(keep)}
    parents = tuple(new_index[nodes[j].parent] if nodes[j].parent >= 0 else -1 for j in keep)

    meta = {
        "source": str(path),
        "format": "bvh",
        "scale": float(scale),
        "scale_source": scale_source,
        "height_file_units": height_file_units,
        "up": up_key,
        "frame_time": frame_time,
        "channels": {n.name: list(n.channels) for n in nodes if not n.is_end_site},
        "end_sites": {
            n.name: {"parent": nodes[n.parent].name, "offset": (axes @ n.offset * scale).tolist()}
            for n in nodes
            if n.is_end_site
        },
    }
    motion = HumanMotion(
        fps=float(fps),
        joint_names=tuple(nodes[j].name for j in keep),
        parents=parents,
        positions=np.ascontiguousarray(positions[:, keep]),
        rotations=np.ascontiguousarray(rotations[:, keep]),
        name=path.stem,
        meta=meta,
    )
    return motion.validate(str(path))
