"""The HIERARCHY section of a BVH file: tokens, joints, offsets and channels, with errors that
name the file and line (``motion.io.bvh``'s parser, first half)."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from motion.format import MotionValidationError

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
