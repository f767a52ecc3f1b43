"""A strict reader for Biovision Hierarchy (BVH) motion files.

The reader accepts only well-formed files: every deviation (a missing section, unbalanced
braces, a wrong channel count, a truncated or non-numeric MOTION block, ...) raises
:class:`MotionFormatError` naming the file and the problem, because a silently misread file
would poison a motion database far from where the mistake was made.

Values are kept as written (file units, file axes, degrees); conversions belong to the
importers that know what a given skeleton means.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from itertools import accumulate
from pathlib import Path

import numpy as np

from racon.motion.errors import MotionFormatError

_POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
_ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
_CHANNEL_NAMES = frozenset(_POSITION_CHANNELS + _ROTATION_CHANNELS)
_KEYWORDS = frozenset({"HIERARCHY", "ROOT", "JOINT", "End", "OFFSET", "CHANNELS", "MOTION"})
_BRACES = frozenset("{}")
_TOKEN = re.compile(r"[{}]|[^\s{}]+")
_FRAMES = re.compile(r"Frames:\s*(.*)")
_FRAME_TIME = re.compile(r"Frame\s+Time:\s*(.*)")
# The numbers np.loadtxt accepts; used only to point at the offending value once it fails.
_NUMBER = re.compile(r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|[-+]?(?:nan|inf|infinity)", re.I)


@dataclass(frozen=True)
class BvhJoint:
    """One ROOT or JOINT block, as written in the file."""

    name: str
    parent: int  # index into BvhData.joints, -1 for the root
    offset: np.ndarray  # (3,) float64, file units
    channels: tuple[str, ...]  # as written, e.g. ("Xposition", ..., "Xrotation")
    end_site: np.ndarray | None  # (3,) offset of an End Site child, if any


@dataclass(frozen=True)
class BvhData:
    """A parsed BVH file: the skeleton, the frame time and the raw channel values."""

    source: str
    joints: tuple[BvhJoint, ...]  # in file (depth-first) order, so parents precede children
    frame_time: float  # seconds
    values: np.ndarray  # (F, total_channels) float64 as in the file

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    def joint_index(self, name: str) -> int:
        for index, joint in enumerate(self.joints):
            if joint.name == name:
                return index
        raise MotionFormatError(self.source, f"no joint named {name!r}")

    def children(self, index: int) -> list[int]:
        if not 0 <= index < len(self.joints):
            raise IndexError(f"joint index {index} out of range 0..{len(self.joints) - 1}")
        return [i for i, joint in enumerate(self.joints) if joint.parent == index]

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) per-joint rotations: the product of its rotation channels in file order.

        "Zrotation Yrotation Xrotation" gives Rz @ Ry @ Rx (intrinsic rotations, the BVH
        convention); a joint without rotation channels gets the identity.
        """
        n_frames, n_joints = len(self.values), len(self.joints)
        rotations = np.tile(np.eye(3), (n_frames, n_joints, 1, 1))
        # Joints sharing an axis order are handled together, so the numpy work is done once
        # per order rather than once per joint.
        groups: dict[str, tuple[list[int], list[list[int]]]] = {}
        for index, (joint, start) in enumerate(
            zip(self.joints, self._channel_starts(), strict=True)
        ):
            rotation_channels = [
                (start + k, channel)
                for k, channel in enumerate(joint.channels)
                if channel in _ROTATION_CHANNELS
            ]
            if rotation_channels:
                axes = "".join(channel[0] for _, channel in rotation_channels)
                joint_ids, column_lists = groups.setdefault(axes, ([], []))
                joint_ids.append(index)
                column_lists.append([column for column, _ in rotation_channels])
        for axes, (joint_ids, column_lists) in groups.items():
            angles = self.values[:, column_lists]  # (F, joints in group, len(axes))
            # Intrinsic rotations compose left to right: "ZYX" -> Rz @ Ry @ Rx.
            product = _axis_rotations(axes[0], angles[..., 0])
            for k in range(1, len(axes)):
                product = product @ _axis_rotations(axes[k], angles[..., k])
            rotations[:, joint_ids] = product
        return rotations

    def local_translations(self) -> np.ndarray:
        """(F, J, 3) translation of each joint from its parent, in file units.

        A position channel REPLACES that axis of the OFFSET, and the root follows the same
        rule (CMU roots have a zero OFFSET, so there it makes no difference).
        """
        # Evidence, all 1,053 Bandai files (6 channels per joint): below the Hips every position
        # channel equals its OFFSET to 1e-5 in every frame, and the Hips' Yposition (~90 cm) is
        # its OFFSET's (93 cm) rather than ~0, so adding would put the hips 1.8 m up.
        offsets = np.stack([joint.offset for joint in self.joints])
        translations = np.tile(offsets, (len(self.values), 1, 1))
        for index, (joint, start) in enumerate(
            zip(self.joints, self._channel_starts(), strict=True)
        ):
            for k, channel in enumerate(joint.channels):
                if channel in _POSITION_CHANNELS:
                    axis = _POSITION_CHANNELS.index(channel)
                    translations[:, index, axis] = self.values[:, start + k]
        return translations

    def forward_kinematics(self) -> tuple[np.ndarray, np.ndarray]:
        """Global joint positions (F, J, 3) and rotations (F, J, 3, 3), in file units and axes."""
        local_rotations = self.local_rotations()
        local_translations = self.local_translations()
        positions = np.empty_like(local_translations)
        rotations = np.empty_like(local_rotations)
        for index, joint in enumerate(self.joints):
            parent = joint.parent
            if parent < 0:
                positions[:, index] = local_translations[:, index]
                rotations[:, index] = local_rotations[:, index]
                continue
            parent_rotation = rotations[:, parent]
            positions[:, index] = positions[:, parent] + np.einsum(
                "fij,fj->fi", parent_rotation, local_translations[:, index]
            )
            rotations[:, index] = parent_rotation @ local_rotations[:, index]
        return positions, rotations

    def _channel_starts(self) -> list[int]:
        """Column of each joint's first channel in ``values``."""
        return list(accumulate((len(joint.channels) for joint in self.joints[:-1]), initial=0))


def _axis_rotations(axis: str, degrees: np.ndarray) -> np.ndarray:
    """Rotation matrices (..., 3, 3) about the coordinate axis "X", "Y" or "Z".

    Built directly rather than with scipy's Rotation.from_euler, which was five times
    slower on a 1,500-frame CMU file.
    """
    radians = np.radians(degrees)
    cos, sin = np.cos(radians), np.sin(radians)
    fixed = "XYZ".index(axis)
    # (a, b) span the plane of rotation, ordered so that a turns towards b.
    a, b = (fixed + 1) % 3, (fixed + 2) % 3
    matrices = np.zeros((*degrees.shape, 3, 3))
    matrices[..., fixed, fixed] = 1.0
    matrices[..., a, a] = cos
    matrices[..., b, b] = cos
    matrices[..., a, b] = -sin
    matrices[..., b, a] = sin
    return matrices


def load_bvh(path: str | Path) -> BvhData:
    """Read and parse a BVH file; UTF-8 (with or without BOM), falling back to Latin-1."""
    raw = Path(path).read_bytes()
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        # Older exporters write joint names in the local 8-bit code page.
        text = raw.decode("latin-1")
    return parse_bvh(text, source=str(path))


def parse_bvh(text: str, source: str = "<string>") -> BvhData:
    """Parse BVH text; ``source`` names the file in error messages."""
    lines = text.removeprefix("\ufeff").splitlines()
    motion_line = next((i for i, line in enumerate(lines) if line.strip() == "MOTION"), None)
    hierarchy_end = len(lines) if motion_line is None else motion_line
    joints = _HierarchyParser(lines[:hierarchy_end], source).parse()
    if motion_line is None:
        raise MotionFormatError(source, "missing MOTION section after the hierarchy")
    labels = [f"{joint.name} {channel}" for joint in joints for channel in joint.channels]
    frame_time, values = _parse_motion(lines, motion_line, labels, source)
    return BvhData(source=source, joints=tuple(joints), frame_time=frame_time, values=values)


@dataclass
class _JointDraft:
    """A joint being read: its End Site may follow its children, so it is frozen last."""

    name: str
    parent: int
    line: int
    offset: np.ndarray
    channels: tuple[str, ...]
    end_site: np.ndarray | None = None

    def freeze(self) -> BvhJoint:
        return BvhJoint(self.name, self.parent, self.offset, self.channels, self.end_site)


class _HierarchyParser:
    """Recursive-descent parser for the HIERARCHY section.

    Grammar (the order every exporter writes, enforced so that channel columns follow
    joint order): ``HIERARCHY ROOT name { OFFSET x y z CHANNELS n ch... child* }`` where a
    child is ``JOINT name { ... }`` or ``End Site { OFFSET x y z }``.
    """

    def __init__(self, lines: list[str], source: str) -> None:
        self._source = source
        self._tokens = [
            (token, number)
            for number, line in enumerate(lines, start=1)
            for token in _TOKEN.findall(line)
        ]
        self._position = 0
        self._drafts: list[_JointDraft] = []

    def parse(self) -> list[BvhJoint]:
        first = self._peek()
        if first is None or first[0] != "HIERARCHY":
            raise self._error(f"missing HIERARCHY keyword at the start{self._found(first)}")
        self._position += 1
        root = self._peek()
        if root is None or root[0] != "ROOT":
            raise self._error(f"missing ROOT joint after HIERARCHY{self._found(root)}")
        self._position += 1
        self._joint(parent=-1, keyword_line=root[1])
        extra = self._peek()
        if extra is not None:
            token, line = extra
            if token == "}":
                raise self._error(f"unbalanced braces: unexpected '}}' at line {line}")
            if token == "ROOT":
                raise self._error(f"a second ROOT at line {line}: only one ROOT is supported")
            raise self._error(f"missing MOTION section after the hierarchy{self._found(extra)}")
        return [draft.freeze() for draft in self._drafts]

    def _joint(self, parent: int, keyword_line: int) -> None:
        name = self._name(keyword_line)
        for earlier in self._drafts:
            if earlier.name == name:
                raise self._error(
                    f"duplicate joint name {name!r} at line {keyword_line} "
                    f"(first defined at line {earlier.line})"
                )
        self._open_brace(f"joint {name!r}", keyword_line)
        offset = self._offset(f"joint {name!r}")
        draft = _JointDraft(name, parent, keyword_line, offset, self._channels(name))
        # The index is taken before the children are read, giving depth-first file order.
        index = len(self._drafts)
        self._drafts.append(draft)
        while True:
            token, line = self._next_in_block(f"joint {name!r}", keyword_line)
            if token == "}":
                return
            if token == "JOINT":
                self._joint(parent=index, keyword_line=line)
            elif token == "End":
                self._end_site(draft, line)
            else:
                raise self._unexpected(token, line, f"joint {name!r}", "JOINT, End Site or '}'")

    def _end_site(self, draft: _JointDraft, keyword_line: int) -> None:
        site = self._peek()
        if site is None or site[0] != "Site" or site[1] != keyword_line:
            raise self._error(f"'End' at line {keyword_line} must be followed by 'Site'")
        self._position += 1
        if draft.end_site is not None:
            raise self._error(
                f"joint {draft.name!r} has more than one End Site (second at line {keyword_line})"
            )
        where = f"End Site of joint {draft.name!r}"
        self._open_brace(where, keyword_line)
        draft.end_site = self._offset(where)
        token, line = self._next_in_block(where, keyword_line)
        if token != "}":
            raise self._unexpected(token, line, where, "'}'")

    def _name(self, keyword_line: int) -> str:
        token = self._peek()
        if token is None or token[1] != keyword_line or token[0] in _BRACES | _KEYWORDS:
            raise self._error(f"joint at line {keyword_line} has no name")
        self._position += 1
        return token[0]

    def _open_brace(self, where: str, keyword_line: int) -> None:
        token = self._peek()
        if token is None or token[0] != "{":
            raise self._error(
                f"expected '{{' after {where} (line {keyword_line}){self._found(token)}"
            )
        self._position += 1

    def _offset(self, where: str) -> np.ndarray:
        line = self._keyword("OFFSET", where)
        words = self._rest_of_line(line)
        if len(words) != 3:
            raise self._error(f"OFFSET of {where} at line {line} needs 3 numbers, got {len(words)}")
        try:
            offset = np.array([float(word) for word in words])
        except ValueError:
            raise self._error(f"non-numeric OFFSET of {where} at line {line}: {words}") from None
        if not np.isfinite(offset).all():
            raise self._error(f"non-finite OFFSET of {where} at line {line}: {words}")
        return offset

    def _channels(self, joint: str) -> tuple[str, ...]:
        line = self._keyword("CHANNELS", f"joint {joint!r}")
        words = self._rest_of_line(line)
        if not words or not words[0].isdecimal():
            raise self._error(f"CHANNELS of joint {joint!r} at line {line} has no channel count")
        declared, names = int(words[0]), tuple(words[1:])
        if declared != len(names):
            raise self._error(
                f"CHANNELS of joint {joint!r} at line {line} declares {declared} channels "
                f"but lists {len(names)}"
            )
        for name in names:
            if name not in _CHANNEL_NAMES:
                raise self._error(
                    f"unknown channel name {name!r} for joint {joint!r} at line {line}"
                )
        if len(set(names)) != len(names):
            raise self._error(f"repeated channel for joint {joint!r} at line {line}: {names}")
        return names

    def _keyword(self, keyword: str, where: str) -> int:
        """Consume ``keyword``, returning its line; a wrong token is reported precisely."""
        token = self._peek()
        if token is None:
            raise self._error(f"expected {keyword} in {where}, found the end of the hierarchy")
        if token[0] != keyword:
            raise self._unexpected(*token, where, keyword)
        self._position += 1
        return token[1]

    def _next_in_block(self, where: str, opened_at: int) -> tuple[str, int]:
        token = self._peek()
        if token is None:
            raise self._error(
                f"unbalanced braces: {where} opened at line {opened_at} is never closed"
            )
        self._position += 1
        return token

    def _rest_of_line(self, line: int) -> list[str]:
        """Consume the tokens left on ``line`` (OFFSET and CHANNELS end at the line's end)."""
        start = self._position
        while (token := self._peek()) is not None and token[1] == line and token[0] not in _BRACES:
            self._position += 1
        return [word for word, _ in self._tokens[start : self._position]]

    def _peek(self) -> tuple[str, int] | None:
        return self._tokens[self._position] if self._position < len(self._tokens) else None

    @staticmethod
    def _found(token: tuple[str, int] | None) -> str:
        if token is None:
            return " (found the end of the hierarchy)"
        return f" (found {token[0]!r} at line {token[1]})"

    def _unexpected(self, token: str, line: int, where: str, expected: str) -> MotionFormatError:
        if token in _BRACES | _KEYWORDS:
            return self._error(f"expected {expected} in {where}, found {token!r} at line {line}")
        return self._error(f"unknown keyword {token!r} at line {line} in {where}")

    def _error(self, problem: str) -> MotionFormatError:
        return MotionFormatError(self._source, problem)


def _parse_motion(
    lines: list[str], motion_line: int, labels: list[str], source: str
) -> tuple[float, np.ndarray]:
    """Read the Frames/Frame Time header and the (F, channels) value block after MOTION."""
    cursor, frames = _header_value(lines, motion_line + 1, _FRAMES, '"Frames:"', source)
    if not frames.isdecimal():
        raise MotionFormatError(
            source, f"Frames: {frames!r} at line {cursor + 1} is not a whole number"
        )
    n_frames = int(frames)
    if n_frames == 0:
        raise MotionFormatError(source, "the file declares zero frames")

    cursor, seconds = _header_value(lines, cursor + 1, _FRAME_TIME, '"Frame Time:"', source)
    frame_time = float(seconds) if _NUMBER.fullmatch(seconds) else float("nan")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise MotionFormatError(
            source, f"Frame Time must be a positive number of seconds, got {seconds!r}"
        )

    first_row = cursor + 1
    rows = lines[first_row:]
    # Trailing blank lines are harmless; blank lines between frames count as (empty) frames.
    while rows and not rows[-1].strip():
        rows.pop()
    if len(rows) != n_frames:
        hint = " (truncated file?)" if len(rows) < n_frames else ""
        raise MotionFormatError(
            source, f"the file declares {n_frames} frames but has {len(rows)} frame rows{hint}"
        )
    values = _parse_rows(rows, first_row, len(labels), source)
    finite = np.isfinite(values)
    if not finite.all():
        frame, column = np.argwhere(~finite)[0]
        raise MotionFormatError(
            source,
            f"NaN or infinite value {values[frame, column]} in frame {frame + 1} "
            f"(line {first_row + frame + 1}), channel {labels[column]}",
        )
    return frame_time, values


def _parse_rows(rows: list[str], first_row: int, n_channels: int, source: str) -> np.ndarray:
    """Parse frame rows in C (np.loadtxt); only on failure walk the rows to say which one."""
    try:
        values = np.loadtxt(rows, dtype=np.float64, comments=None, ndmin=2)
    except ValueError:
        values = None
    if values is not None and values.shape == (len(rows), n_channels):
        return values
    for frame, row in enumerate(rows, start=1):
        words = row.split()
        where = f"frame {frame} (line {first_row + frame})"
        if len(words) != n_channels:
            raise MotionFormatError(
                source, f"{where} has {len(words)} values, expected {n_channels}"
            )
        bad = next((word for word in words if not _NUMBER.fullmatch(word)), None)
        if bad is not None:
            raise MotionFormatError(source, f"non-numeric value {bad!r} in {where}")
    raise MotionFormatError(source, "the MOTION values could not be parsed")


def _header_value(
    lines: list[str], index: int, pattern: re.Pattern[str], label: str, source: str
) -> tuple[int, str]:
    """Find the next non-blank line, which must match ``pattern``; return its index and value."""
    while index < len(lines) and not lines[index].strip():
        index += 1
    match = pattern.fullmatch(lines[index].strip()) if index < len(lines) else None
    if match is None:
        found = f"line {index + 1}" if index < len(lines) else "the end of the file"
        raise MotionFormatError(source, f"missing {label} line after MOTION (at {found})")
    return index, match[1].strip()
