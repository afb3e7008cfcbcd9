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

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from motion.format import MotionValidationError
from motion.human import HumanMotion

__all__ = ["Y_UP_TO_Z_UP", "read_bvh"]

# (x, y, z) Y-up  ->  (z, x, y) Z-up.
Y_UP_TO_Z_UP = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])

CM_HEIGHT_THRESHOLD = 3.0  # file-unit standing height above which the file is taken as cm

_ROTATION_CHANNELS = {"xrotation": "X", "yrotation": "Y", "zrotation": "Z"}
_POSITION_CHANNELS = {"xposition": 0, "yposition": 1, "zposition": 2}
_CANONICAL = {
    "xposition": "Xposition",
    "yposition": "Yposition",
    "zposition": "Zposition",
    "xrotation": "Xrotation",
    "yrotation": "Yrotation",
    "zrotation": "Zrotation",
}
_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(\S*)\s*$", re.IGNORECASE)
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S*)\s*$", re.IGNORECASE)


@dataclass
class _Node:
    name: str
    parent: int
    line: int
    is_end_site: bool = False
    offset: np.ndarray | None = None
    channels: list[str] = field(default_factory=list)  # canonical names
    has_channels: bool = False
    first_channel: int = 0  # index of this joint's first value in a frame line


class _Tokens:
    """Whitespace tokens of the HIERARCHY section, each with its 1-based line number."""

    def __init__(self, path: Path, lines: list[str], start: int, stop: int) -> None:
        self.path = path
        self.items: list[tuple[str, int]] = []
        for i in range(start, stop):
            # braces may touch other tokens ("{" / "}" written without spaces)
            spaced = lines[i].replace("{", " { ").replace("}", " } ")
            self.items.extend((tok, i + 1) for tok in spaced.split())
        self.pos = 0
        self.last_line = stop

    def error(self, line: int, message: str) -> MotionValidationError:
        return MotionValidationError(f"{self.path}: line {line}: {message}")

    def peek(self) -> tuple[str, int] | None:
        return self.items[self.pos] if self.pos < len(self.items) else None

    def next(self, what: str) -> tuple[str, int]:
        item = self.peek()
        if item is None:
            raise self.error(self.last_line, f"HIERARCHY ends early: expected {what}")
        self.pos += 1
        return item

    def rest_of_line(self, line: int) -> list[str]:
        out = []
        while (item := self.peek()) is not None and item[1] == line and item[0] not in ("{", "}"):
            out.append(item[0])
            self.pos += 1
        return out


def _parse_hierarchy(tokens: _Tokens) -> list[_Node]:
    nodes: list[_Node] = []

    def parse_block(index: int) -> None:
        node = nodes[index]
        tok, line = tokens.next(f"'{{' after {_label(node)}")
        if tok != "{":
            raise tokens.error(line, f"expected '{{' after {_label(node)}, got {tok!r}")
        while True:
            tok, line = tokens.next(f"'}}' closing {_label(node)} (opened line {node.line})")
            if tok == "}":
                break
            if tok == "OFFSET":
                if node.offset is not None:
                    raise tokens.error(line, f"{_label(node)} has a second OFFSET")
                values = tokens.rest_of_line(line)
                node.offset = _floats(tokens, line, values, 3, f"OFFSET of {_label(node)}")
            elif tok == "CHANNELS":
                if node.is_end_site:
                    raise tokens.error(line, f"{_label(node)} cannot have CHANNELS")
                if node.has_channels:
                    raise tokens.error(line, f"{_label(node)} has a second CHANNELS line")
                node.channels = _channels(tokens, line, tokens.rest_of_line(line), node)
                node.has_channels = True
            elif tok == "JOINT":
                if node.is_end_site:
                    raise tokens.error(line, f"{_label(node)} cannot have child joints")
                parse_joint(line, parent=index)
            elif tok == "End":
                site, site_line = tokens.next("'Site' after 'End'")
                if site != "Site":
                    raise tokens.error(site_line, f"expected 'End Site', got 'End {site}'")
                if node.is_end_site:
                    raise tokens.error(line, f"{_label(node)} cannot contain an End Site")
                nodes.append(_Node(name=f"{node.name}_end", parent=index, line=line, is_end_site=True))
                parse_block(len(nodes) - 1)
            elif tok in ("ROOT", "MOTION", "HIERARCHY"):
                raise tokens.error(line, f"unexpected {tok!r} inside {_label(node)} (missing '}}'?)")
            else:
                raise tokens.error(line, f"unexpected token {tok!r} in {_label(node)}")
        if node.offset is None:
            raise tokens.error(node.line, f"{_label(node)} has no OFFSET")
        if not node.is_end_site and not node.has_channels:
            raise tokens.error(node.line, f"{_label(node)} has no CHANNELS line")

    def parse_joint(keyword_line: int, parent: int) -> None:
        name_tokens = tokens.rest_of_line(keyword_line)
        if not name_tokens:
            raise tokens.error(keyword_line, "joint without a name")
        nodes.append(_Node(name=" ".join(name_tokens), parent=parent, line=keyword_line))
        parse_block(len(nodes) - 1)

    first = tokens.peek()
    if first is None or first[0] != "ROOT":
        line = first[1] if first else tokens.last_line
        got = repr(first[0]) if first else "nothing"
        raise tokens.error(line, f"expected 'ROOT <name>' after HIERARCHY, got {got}")
    while (item := tokens.peek()) is not None:
        tok, line = item
        if tok != "ROOT":
            raise tokens.error(line, f"unexpected token {tok!r} between HIERARCHY and MOTION")
        tokens.pos += 1
        parse_joint(line, parent=-1)

    # channel layout of a frame line
    index = 0
    for node in nodes:
        node.first_channel = index
        index += len(node.channels)

    seen: set[str] = set()
    for node in nodes:
        if node.is_end_site:
            continue
        if node.name in seen:
            raise tokens.error(node.line, f"duplicate joint name {node.name!r}")
        seen.add(node.name)
    # end-site names must not collide with a joint
    for node in nodes:
        if node.is_end_site:
            base, k = node.name, 1
            while node.name in seen:
                k += 1
                node.name = f"{base}{k}"
            seen.add(node.name)
    return nodes


def _label(node: _Node) -> str:
    if node.is_end_site:
        return f"End Site of joint {node.name.removesuffix('_end')!r}"
    return f"joint {node.name!r}"


def _floats(tokens: _Tokens, line: int, values: list[str], count: int, what: str) -> np.ndarray:
    if len(values) != count:
        raise tokens.error(line, f"{what} needs {count} numbers, got {len(values)}: {' '.join(values)!r}")
    try:
        out = np.array([float(v) for v in values])
    except ValueError:
        raise tokens.error(line, f"{what} is not numeric: {' '.join(values)!r}") from None
    if not np.isfinite(out).all():
        raise tokens.error(line, f"{what} has a non-finite value: {' '.join(values)!r}")
    return out


def _channels(tokens: _Tokens, line: int, values: list[str], node: _Node) -> list[str]:
    if not values:
        raise tokens.error(line, f"CHANNELS of {_label(node)} has no count")
    try:
        count = int(values[0])
    except ValueError:
        raise tokens.error(
            line, f"CHANNELS count of {_label(node)} is not an integer: {values[0]!r}"
        ) from None
    names = values[1:]
    if count != len(names):
        raise tokens.error(line, f"CHANNELS of {_label(node)} says {count} but lists {len(names)}: {names}")
    out = []
    for raw in names:
        key = raw.lower()
        if key not in _CANONICAL:
            raise tokens.error(
                line,
                f"unknown channel {raw!r} in {_label(node)}; valid channels: {', '.join(_CANONICAL.values())}",
            )
        if _CANONICAL[key] in out:
            raise tokens.error(line, f"channel {raw!r} appears twice in {_label(node)}")
        out.append(_CANONICAL[key])
    return out


def _find_section(lines: list[str], keyword: str, start: int = 0) -> int | None:
    for i in range(start, len(lines)):
        parts = lines[i].split()
        if parts and parts[0].upper() == keyword:
            return i
    return None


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
