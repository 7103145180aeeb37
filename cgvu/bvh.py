"""BVH text <-> (Skeleton, Motion), lossless, for any skeleton.

Supported: any joint count, any channels per joint (typically 6 on the root and 3 elsewhere), any
Euler order per joint (read from its CHANNELS line), End Site offsets (``End Site`` or ``End site``,
the spelling is kept; a file that mixes both is written with the first), any frame time (its
printed text is kept). Values are kept exactly as parsed (float64, degrees and the
file's length unit); writing uses the input's printed precision, so read -> write -> read returns
the same hierarchy and the same channel values.

No torch and no rotations here: see ``cgvu.skeleton`` for forward kinematics and
``cgvu.representation`` for the pose representation.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import NoReturn

import numpy as np

from cgvu.io import atomic_write_text

POSITION_CHANNELS = ("Xposition", "Yposition", "Zposition")
ROTATION_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")
VALID_CHANNELS = POSITION_CHANNELS + ROTATION_CHANNELS


class BVHError(ValueError):
    """A BVH file that cannot be parsed; the message names the file and line."""


@dataclass
class Skeleton:
    """A joint hierarchy, in file (depth-first) order; parents always precede children.

    names:     (J,) joint names
    parents:   (J,) parent index, -1 for the root
    offsets:   (J, 3) OFFSET of each joint relative to its parent (file units, cm in our data)
    channels:  per joint the tuple of channel names, in file order
    end_sites: per joint the End Site OFFSET (3,) or None
    end_site_keyword: ``"End Site"`` or ``"End site"``, as the file spelled it
    """

    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_sites: list[np.ndarray | None]
    end_site_keyword: str = "End Site"

    def __post_init__(self):
        self.parents = np.asarray(self.parents, dtype=np.int64)
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        n = len(self.names)
        if not (len(self.parents) == len(self.offsets) == len(self.channels) == len(self.end_sites) == n):
            raise ValueError("skeleton fields must all have one entry per joint")
        for j, p in enumerate(self.parents):
            if (j == 0) != (p == -1) or p >= j:
                raise ValueError(f"joint {self.names[j]!r}: parent index {p} must precede it (root first)")

    @property
    def n_joints(self) -> int:
        """Joints in the skeleton (J)."""
        return len(self.names)

    @property
    def n_channels(self) -> int:
        """Channels of one motion frame (C), summed over the joints."""
        return sum(len(c) for c in self.channels)

    def channel_slices(self) -> list[slice]:
        """Per joint the slice of its channels in a motion frame."""
        out, start = [], 0
        for ch in self.channels:
            out.append(slice(start, start + len(ch)))
            start += len(ch)
        return out

    def rotation_order(self, j: int) -> str:
        """Intrinsic Euler order of joint j, e.g. ``"ZXY"``, from its CHANNELS line."""
        order = "".join(c[0] for c in self.channels[j] if c in ROTATION_CHANNELS)
        if len(order) != 3:
            raise ValueError(f"joint {self.names[j]!r} has {len(order)} rotation channels, need 3")
        return order

    def index(self, name: str) -> int:
        """Index of the joint called ``name``; raises KeyError if the skeleton has none."""
        try:
            return self.names.index(name)
        except ValueError:
            raise KeyError(f"no joint named {name!r} in this skeleton") from None

    def signature(self) -> dict:
        """A JSON-able description that identifies the skeleton (checkpoint compatibility)."""
        return {
            "names": list(self.names),
            "parents": self.parents.tolist(),
            "offsets": self.offsets.round(6).tolist(),
            "channels": [list(c) for c in self.channels],
            "end_sites": [None if e is None else np.round(e, 6).tolist() for e in self.end_sites],
            "end_site_keyword": self.end_site_keyword,
        }

    @classmethod
    def from_signature(cls, sig: dict) -> "Skeleton":
        """The skeleton a :meth:`signature` dict describes (as saved in a checkpoint)."""
        return cls(
            names=list(sig["names"]),
            parents=np.array(sig["parents"]),
            offsets=np.array(sig["offsets"], dtype=np.float64),
            channels=[tuple(c) for c in sig["channels"]],
            end_sites=[None if e is None else np.array(e, dtype=np.float64) for e in sig["end_sites"]],
            end_site_keyword=sig.get("end_site_keyword", "End Site"),
        )

    def same_as(self, other: "Skeleton") -> bool:
        """True when ``other`` has the same joints, parents, channels and offsets (within 1e-5 file units)."""
        return (
            self.names == other.names
            and np.array_equal(self.parents, other.parents)
            and self.channels == other.channels
            and np.allclose(self.offsets, other.offsets, atol=1e-5)
        )


@dataclass
class Motion:
    """Channel values of every frame, exactly as in the file.

    values: (T, C) float64, C = skeleton.n_channels, degrees for rotations, file units for positions
    frame_time: seconds per frame (1 / fps)
    decimals: printed precision of the values (None = shortest exact repr)
    """

    skeleton: Skeleton
    values: np.ndarray
    frame_time: float
    decimals: int | None = 6
    frame_time_text: str | None = field(default=None, repr=False)

    def __post_init__(self):
        self.values = np.asarray(self.values, dtype=np.float64)
        if self.values.ndim != 2 or self.values.shape[1] != self.skeleton.n_channels:
            raise ValueError(f"motion values must be (frames, {self.skeleton.n_channels}), got {self.values.shape}")
        if not self.frame_time > 0:
            raise ValueError(f"frame time must be positive, got {self.frame_time}")

    @property
    def n_frames(self) -> int:
        """Frames in the motion (T)."""
        return self.values.shape[0]

    @property
    def fps(self) -> float:
        """Frames per second (1 / frame_time)."""
        return 1.0 / self.frame_time


_NUM = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
# the MOTION section's two header lines (also read alone by cgvu.corpus.genea, for a file's duration)
FRAMES_LINE = re.compile(r"^\s*Frames:\s*(\d+)\s*$")
FRAME_TIME_LINE = re.compile(rf"^\s*Frame Time:\s*({_NUM})\s*$")


def _decimals_of(body_text: str) -> int | None:
    """Printed precision of the number tokens in ``body_text``: the most decimals of any token (every
    frame is scanned, not a sample); None (shortest exact repr) if a token uses an exponent or has
    more than 9 decimals."""
    if "e" in body_text or "E" in body_text:
        return None
    b = np.frombuffer(body_text.encode(), dtype=np.uint8)
    dots = np.flatnonzero(b == ord("."))
    if not dots.size:
        return 0
    stops = np.append(np.flatnonzero((b < ord("0")) | (b > ord("9"))), len(b))  # non-digits, then the end
    most = int((stops[np.searchsorted(stops, dots, side="right")] - dots - 1).max())  # digits after each '.'
    return most if most <= 9 else None


def _fail(source: str, lineno: int, msg: str) -> NoReturn:
    raise BVHError(f"{source}, line {lineno}: {msg}")


@dataclass
class _Hierarchy:
    """The HIERARCHY section read so far: per-joint fields in file order and the open blocks.

    One method per keyword; each takes the line's tokens and its 1-based line number (for errors)."""

    source: str
    names: list[str] = field(default_factory=list)
    parents: list[int] = field(default_factory=list)
    offsets: list[np.ndarray | None] = field(default_factory=list)
    channels: list[tuple[str, ...] | None] = field(default_factory=list)
    end_sites: list[np.ndarray | None] = field(default_factory=list)
    end_kw: str = "End Site"
    seen_end: bool = False
    stack: list[int] = field(default_factory=list)  # joint indices; -2 marks an End Site block
    pending: tuple[str, int] | None = None  # ('joint', idx) or ('end', parent_idx) awaiting '{'
    end_parent: int = -1  # the joint whose End Site block is (or was last) open

    def fail(self, lineno: int, msg: str) -> NoReturn:
        """Raise BVHError naming the file and 1-based line ``lineno``."""
        _fail(self.source, lineno, msg)

    def line(self, raw: str, i: int) -> bool:
        """Read one non-blank, stripped line; True once the ROOT block has closed."""
        tok = raw.split()
        key = tok[0]
        if self.pending is not None and key != "{":
            what = "End Site" if self.pending[0] == "end" else f"joint {self.names[self.pending[1]]!r}"
            self.fail(i, f"expected '{{' to open {what}, got {raw!r}")
        if key in ("ROOT", "JOINT"):
            self.joint(tok, i)
        elif key == "End":
            self.end_site(raw, i)
        elif key == "{":
            self.open(i)
        elif key == "}":
            return self.close(i)
        elif key == "OFFSET":
            self.offset(tok, i)
        elif key == "CHANNELS":
            self.channels_line(tok, i)
        elif key == "MOTION":
            self.fail(i, f"MOTION inside the HIERARCHY: unbalanced braces ({len(self.stack)} block(s) still open)")
        else:
            self.fail(i, f"unexpected {key!r} in HIERARCHY")
        return False

    def joint(self, tok: list[str], i: int) -> None:
        """ROOT or JOINT line: add the named joint under the open block; its '{' is expected next."""
        key = tok[0]
        if len(tok) < 2:
            self.fail(i, f"{key} without a joint name")
        if key == "ROOT" and (self.names or self.stack):
            self.fail(i, "only one ROOT is supported")
        if key == "JOINT" and not self.stack:
            self.fail(i, "JOINT outside of any joint block")
        parent = self.stack[-1] if self.stack else -1
        if parent == -2:
            self.fail(i, "JOINT inside an End Site block")
        self.names.append(" ".join(tok[1:]))
        self.parents.append(parent)
        self.offsets.append(None)
        self.channels.append(None)
        self.end_sites.append(None)
        self.pending = ("joint", len(self.names) - 1)

    def end_site(self, raw: str, i: int) -> None:
        """End Site line of the open joint (at most one per joint); keeps the file's spelling of the keyword."""
        if not self.stack or self.stack[-1] < 0:
            self.fail(i, "End Site outside of a joint block")
        if raw.lower() != "end site":
            self.fail(i, f"expected 'End Site', got {raw!r}")
        if self.end_sites[self.stack[-1]] is not None:
            self.fail(i, f"joint {self.names[self.stack[-1]]!r} has a second End Site")
        self.end_kw = self.end_kw if self.seen_end else raw  # a file mixing both spellings keeps its first
        self.seen_end = True
        self.pending = ("end", self.stack[-1])

    def open(self, i: int) -> None:
        """'{' line: open the block of the ROOT, JOINT or End Site just read."""
        if self.pending is None:
            self.fail(i, "'{' without a preceding ROOT, JOINT or End Site")
        kind, idx = self.pending
        self.stack.append(idx if kind == "joint" else -2)
        if kind == "end":
            self.end_parent = idx
        self.pending = None

    def close(self, i: int) -> bool:
        """'}' line: close the innermost block, which must have had its OFFSET; True when the hierarchy is complete."""
        if not self.stack:
            self.fail(i, "unbalanced '}'")
        top = self.stack.pop()
        if top >= 0 and (self.offsets[top] is None):
            self.fail(i, f"joint {self.names[top]!r} has no OFFSET")
        if top == -2 and self.end_sites[self.end_parent] is None:
            self.fail(i, f"End Site of joint {self.names[self.end_parent]!r} has no OFFSET")
        return not self.stack

    def offset(self, tok: list[str], i: int) -> None:
        """OFFSET line: the open joint's (or End Site's) offset, 3 numbers in file units."""
        if len(tok) != 4:
            self.fail(i, f"OFFSET needs 3 numbers, got {len(tok) - 1}")
        try:
            vec = np.array([float(t) for t in tok[1:]])
        except ValueError:
            self.fail(i, f"OFFSET values must be numbers, got {tok[1:]}")
        if not self.stack:
            self.fail(i, "OFFSET outside of a block")
        if self.stack[-1] == -2:
            self.end_sites[self.end_parent] = vec
        else:
            self.offsets[self.stack[-1]] = vec

    def channels_line(self, tok: list[str], i: int) -> None:
        """CHANNELS line: the open joint's channel names, checked against its count and :data:`VALID_CHANNELS`."""
        if not self.stack or self.stack[-1] < 0:
            self.fail(i, "CHANNELS outside of a joint block")
        try:
            n = int(tok[1])
        except (IndexError, ValueError):
            self.fail(i, "CHANNELS needs a count")
        chans = tuple(tok[2:])
        if len(chans) != n:
            self.fail(i, f"CHANNELS says {n} channels but lists {len(chans)}")
        bad = [c for c in chans if c not in VALID_CHANNELS]
        if bad:
            self.fail(i, f"unknown channel name(s) {bad}; expected some of {VALID_CHANNELS}")
        self.channels[self.stack[-1]] = chans


def _parse_hierarchy(lines: list[str], source: str) -> tuple[_Hierarchy, int]:
    """Read the HIERARCHY section (leading blank lines allowed) up to its ROOT block's closing brace.

    Returns the hierarchy (joints without CHANNELS get ``()``) and the index of the next line."""
    i = 0
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines) or lines[i].strip() != "HIERARCHY":
        _fail(source, i + 1, "expected 'HIERARCHY' at the start of a BVH file")
    i += 1
    h = _Hierarchy(source)
    while i < len(lines):
        raw = lines[i].strip()
        i += 1
        if raw and h.line(raw, i):
            break
    else:
        _fail(source, len(lines), "file ends inside the HIERARCHY (unbalanced braces)")
    if not h.names:
        _fail(source, i, "no ROOT joint")
    h.channels = [() if c is None else c for c in h.channels]
    return h, i


def _parse_motion_header(lines: list[str], i: int, source: str) -> tuple[int, str, int]:
    """Read 'MOTION', 'Frames: N' and 'Frame Time: S' from line index ``i`` (blank lines before allowed).

    Returns the frame count, the frame time as printed and the index of the first frame line."""
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i < len(lines) and lines[i].strip() == "}":
        _fail(source, i + 1, "unbalanced '}' after the ROOT block closed")
    if i >= len(lines) or lines[i].strip() != "MOTION":
        _fail(source, i + 1, "expected 'MOTION' after the hierarchy")
    i += 1
    m = FRAMES_LINE.match(lines[i]) if i < len(lines) else None
    if not m:
        _fail(source, i + 1, "expected 'Frames: <count>'")
    n_frames = int(m.group(1))
    i += 1
    m = FRAME_TIME_LINE.match(lines[i]) if i < len(lines) else None
    if not m:
        _fail(source, i + 1, "expected 'Frame Time: <seconds>'")
    frame_time_text = m.group(1)
    frame_time = float(frame_time_text)
    if frame_time <= 0:
        _fail(source, i + 1, f"Frame Time must be positive, got {frame_time}")
    return n_frames, frame_time_text, i + 1


def _parse_frames(lines: list[str], i: int, n_frames: int, n_ch: int, source: str) -> tuple[np.ndarray, int | None]:
    """Read the frame lines from index ``i`` (blank lines skipped): exactly ``n_frames`` lines of
    ``n_ch`` finite numbers each. Returns the values (n_frames, n_ch) float64 and their printed
    precision (:func:`_decimals_of`; 6 without frames)."""
    line_no = [k + 1 for k in range(i, len(lines)) if lines[k].strip()]  # 1-based, blank lines skipped
    rows = [lines[k - 1].split() for k in line_no]  # (T,) token lists
    if len(rows) < n_frames:
        _fail(source, len(lines), f"file is truncated: header says {n_frames} frames, found {len(rows)}")
    if len(rows) > n_frames:
        _fail(source, line_no[n_frames], f"header says {n_frames} frames but there are {len(rows)} frame lines")
    counts = np.fromiter(map(len, rows), dtype=np.int64, count=len(rows))
    wrong = np.flatnonzero(counts != n_ch)
    if wrong.size:
        k = int(wrong[0])
        _fail(source, line_no[k], f"frame {k} has {counts[k]} values, expected {n_ch}")
    try:
        values = np.array([t for row in rows for t in row], dtype=np.float64).reshape(n_frames, n_ch)
    except ValueError:
        for k, row in enumerate(rows):
            try:
                np.array(row, dtype=np.float64)
            except ValueError:
                _fail(source, line_no[k], f"frame {k} holds a value that is not a number")
        raise
    if not np.isfinite(values).all():
        k = int(np.argwhere(~np.isfinite(values))[0, 0])
        _fail(source, line_no[k], f"frame {k} holds a non-finite value")
    decimals = _decimals_of("\n".join(lines[k - 1] for k in line_no)) if rows else 6
    return values, decimals


def parse(text: str, source: str = "<string>") -> Motion:
    """Parse BVH text: the hierarchy, the motion header, the frames. Raises BVHError naming
    ``source`` and the line for malformed input."""
    lines = text.splitlines()
    h, i = _parse_hierarchy(lines, source)
    n_frames, frame_time_text, i = _parse_motion_header(lines, i, source)
    skel = Skeleton(h.names, h.parents, h.offsets, h.channels, h.end_sites, h.end_kw)
    values, decimals = _parse_frames(lines, i, n_frames, skel.n_channels, source)
    return Motion(skel, values, float(frame_time_text), decimals=decimals, frame_time_text=frame_time_text)


def read(path: str | os.PathLike) -> Motion:
    """Read a BVH file."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig", errors="strict")
    except FileNotFoundError:
        raise FileNotFoundError(f"BVH file not found: {path}") from None
    except UnicodeDecodeError as e:
        raise BVHError(f"{path}: not a text BVH file ({e})") from None
    return parse(text, source=str(path))


def _fmt_offset(x: float) -> str:
    """An OFFSET number: 6 decimals when that reads back exactly, else the shortest exact repr."""
    x = float(x)
    text = f"{x:.6f}"
    return text if float(text) == x else repr(x)


def dumps(motion: Motion, decimals: int | None | str = "same") -> str:
    """BVH text for ``motion``; ``decimals="same"`` keeps the motion's printed precision."""
    if decimals == "same":
        decimals = motion.decimals
    sk = motion.skeleton
    out = ["HIERARCHY"]
    children: dict[int, list[int]] = {j: [] for j in range(sk.n_joints)}
    for j in range(1, sk.n_joints):
        children[int(sk.parents[j])].append(j)

    def offs(v):
        return " ".join(map(_fmt_offset, v))

    def emit(j: int, depth: int):
        ind = "\t" * depth
        out.append(f"{ind}{'ROOT' if j == 0 else 'JOINT'} {sk.names[j]}")
        out.append(f"{ind}{{")
        out.append(f"{ind}\tOFFSET {offs(sk.offsets[j])}")
        if sk.channels[j]:
            out.append(f"{ind}\tCHANNELS {len(sk.channels[j])} {' '.join(sk.channels[j])}")
        for c in children[j]:
            emit(c, depth + 1)
        if sk.end_sites[j] is not None:
            out.append(f"{ind}\t{sk.end_site_keyword}")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {offs(sk.end_sites[j])}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    emit(0, 0)
    out.append("MOTION")
    out.append(f"Frames: {motion.n_frames}")
    ft = motion.frame_time_text  # the file's own text, unless frame_time has been changed since
    if ft is None or float(ft) != motion.frame_time:
        ft = f"{motion.frame_time:.6f}"
    out.append(f"Frame Time: {ft}")
    if decimals is None:
        rows = (" ".join(map(repr, row)) for row in motion.values.tolist())
    else:
        fmt = " ".join([f"%.{decimals}f"] * motion.values.shape[1])
        rows = (fmt % tuple(row) for row in motion.values.tolist())
    out.extend(rows)
    return "\n".join(out) + "\n"


def write(motion: Motion, path: str | os.PathLike, decimals: int | None | str = "same") -> Path:
    """Write ``motion`` to ``path`` atomically (no partial file on failure)."""
    return atomic_write_text(path, dumps(motion, decimals))
