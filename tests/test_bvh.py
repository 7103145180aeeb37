"""cgvu.bvh: the golden file parses to exact values; read -> write -> read is lossless (golden, SeG,
GENEA); malformed files raise BVHError naming the line; writes are atomic."""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np
import pytest

from cgvu import bvh
from tests.conftest import (
    GOLDEN_BVH,
    GOLDEN_CHANNELS,
    GOLDEN_END_SITES,
    GOLDEN_NAMES,
    GOLDEN_OFFSETS,
    GOLDEN_PARENTS,
    GOLDEN_VALUES,
)

SEG_SAMPLE_STEP = 18  # every 18th of the 544 sorted takes: 31 takes, about 1 s (all 544 take ~12 s)


def assert_same_motion(a: bvh.Motion, b: bvh.Motion):
    """Identical hierarchy, end sites, keyword spelling, frame time and channel values (exact)."""
    sa, sb = a.skeleton, b.skeleton
    assert sa.names == sb.names
    np.testing.assert_array_equal(sa.parents, sb.parents)
    np.testing.assert_array_equal(sa.offsets, sb.offsets)
    assert sa.channels == sb.channels
    assert len(sa.end_sites) == len(sb.end_sites)
    for ea, eb in zip(sa.end_sites, sb.end_sites):
        assert (ea is None) == (eb is None)
        if ea is not None:
            np.testing.assert_array_equal(ea, eb)
    assert sa.end_site_keyword == sb.end_site_keyword
    assert a.frame_time == b.frame_time and a.frame_time_text == b.frame_time_text
    assert a.values.shape == b.values.shape
    np.testing.assert_array_equal(a.values, b.values)
    # -0.0 stays -0.0 (GENEA files print it)
    np.testing.assert_array_equal(np.signbit(a.values), np.signbit(b.values))


def round_trip(motion: bvh.Motion, tmp_path: Path) -> bvh.Motion:
    out = bvh.write(motion, tmp_path / "out.bvh")
    return bvh.read(out)


# --- the golden file -------------------------------------------------------------------------------


def test_golden_parses_to_exact_values(golden_bvh):
    m = bvh.read(golden_bvh)
    sk = m.skeleton
    assert sk.names == GOLDEN_NAMES
    assert sk.parents.tolist() == GOLDEN_PARENTS
    np.testing.assert_array_equal(sk.offsets, np.array(GOLDEN_OFFSETS, dtype=float))
    assert sk.channels == GOLDEN_CHANNELS
    for got, want in zip(sk.end_sites, GOLDEN_END_SITES):
        assert (got is None) == (want is None)
        if want is not None:
            np.testing.assert_array_equal(got, want)
    assert sk.end_site_keyword == "End Site"  # the file's first spelling
    assert [sk.rotation_order(j) for j in range(4)] == ["XYZ", "ZXY", "ZXY", "ZYX"]
    assert sk.n_joints == 4 and sk.n_channels == 15
    assert [(s.start, s.stop) for s in sk.channel_slices()] == [(0, 6), (6, 9), (9, 12), (12, 15)]
    assert m.n_frames == 3 and m.values.shape == (3, 15) and m.values.dtype == np.float64
    np.testing.assert_array_equal(m.values, GOLDEN_VALUES)
    assert m.values[2, 14] == 6.5 and m.values[1, 0] == 1.5  # ramp spot checks
    assert m.frame_time == 0.016667 and m.frame_time_text == "0.016667"
    assert m.decimals == 2
    assert sk.index("Head") == 2
    with pytest.raises(KeyError, match="Spine1"):
        sk.index("Spine1")


def test_golden_round_trip(golden_bvh, tmp_path):
    m = bvh.read(golden_bvh)
    m2 = round_trip(m, tmp_path)
    assert_same_motion(m, m2)
    text = (tmp_path / "out.bvh").read_text()
    assert "Frame Time: 0.016667\n" in text
    assert text.splitlines()[-1] == "3.00 3.25 3.50 3.75 4.00 4.25 4.50 4.75 5.00 5.25 5.50 5.75 6.00 6.25 6.50"
    assert bvh.dumps(m2) == text  # writing is deterministic / idempotent


def test_lower_case_end_site_spelling_is_kept(tmp_path):
    text = GOLDEN_BVH.replace("End Site", "End site")
    m = bvh.parse(text)
    assert m.skeleton.end_site_keyword == "End site"
    out = bvh.dumps(m)
    assert out.count("End site") == 2 and "End Site" not in out
    assert_same_motion(m, bvh.parse(out))


def test_skeleton_signature_round_trip(golden_bvh):
    sk = bvh.read(golden_bvh).skeleton
    back = bvh.Skeleton.from_signature(sk.signature())
    assert back.same_as(sk) and back.end_site_keyword == sk.end_site_keyword
    assert [None if e is None else e.tolist() for e in back.end_sites] == GOLDEN_END_SITES


def test_full_precision_offsets_survive(tmp_path):
    text = GOLDEN_BVH.replace("OFFSET 3.000000 8.000000 0.000000", "OFFSET 3.1234567890123 8.0 -0.0")
    m = bvh.parse(text)
    assert m.skeleton.offsets[3, 0] == 3.1234567890123
    assert_same_motion(m, bvh.parse(bvh.dumps(m)))


def test_precision_is_taken_from_every_frame():
    """A middle frame printed with more decimals than the first and last must not be rounded."""
    lines = GOLDEN_BVH.splitlines()
    lines[-2] = lines[-2].replace("1.50", "1.5012345", 1)
    m = bvh.parse("\n".join(lines))
    assert m.values[1, 0] == 1.5012345
    assert_same_motion(m, bvh.parse(bvh.dumps(m)))


def test_exponents_and_blank_lines():
    lines = GOLDEN_BVH.splitlines()
    lines[-1] = lines[-1].replace("3.00", "3e0", 1)
    lines.insert(len(lines) - 1, "")  # a blank line between frames is ignored
    m = bvh.parse("\n".join(lines) + "\n\n")
    assert m.n_frames == 3 and m.values[2, 0] == 3.0 and m.decimals is None
    assert_same_motion(m, bvh.parse(bvh.dumps(m)))


def test_changed_frame_time_is_written(golden_bvh):
    m = dataclasses.replace(bvh.read(golden_bvh), frame_time=0.05)  # keeps the old frame_time_text
    assert "Frame Time: 0.050000\n" in bvh.dumps(m)
    assert bvh.parse(bvh.dumps(m)).frame_time == 0.05


def test_zero_frames_round_trip():
    text = GOLDEN_BVH.split("Frames: 3")[0] + "Frames: 0\nFrame Time: 0.05\n"
    m = bvh.parse(text)
    assert m.values.shape == (0, 15)
    assert_same_motion(m, bvh.parse(bvh.dumps(m)))


# --- real files ---------------------------------------------------------------------------------


def test_seg_takes_round_trip(seg_bvh_files, tmp_path):
    """Real SeG takes read, write and read back unchanged (their speed is the benchmark's:
    ``python -m cgvu bench`` times BVH writing; a timed assertion here failed on a busy machine)."""
    sample = seg_bvh_files[::SEG_SAMPLE_STEP]
    for f in sample:
        m = bvh.read(f)
        assert m.skeleton.n_joints == 51 and m.skeleton.n_channels == 6 + 3 * 50
        assert m.frame_time_text == "0.016667"
        assert all(m.skeleton.rotation_order(j) == "ZXY" for j in range(51))
        m2 = round_trip(m, tmp_path)
        assert_same_motion(m, m2)


def test_genea_files_round_trip_exactly(genea_bvh_files, tmp_path):
    for f in genea_bvh_files:
        m = bvh.read(f)
        sk = m.skeleton
        assert sk.n_joints == 57 and "pCube4" in sk.names
        assert sk.end_site_keyword == "End site"
        assert m.n_frames == 520 and m.frame_time == 0.05
        assert m.decimals is None  # full-precision floats -> shortest exact repr
        m2 = round_trip(m, tmp_path)
        assert_same_motion(m, m2)
        # every value token of the source file reads back as the same float
        src = f.read_text().split("Frame Time:")[1].split()[1:]
        np.testing.assert_array_equal(np.array(src, dtype=float), m2.values.ravel())
        out = (tmp_path / "out.bvh").read_text()
        assert out.count("End site") == f.read_text().count("End site")


# --- malformed input -----------------------------------------------------------------------------


def _lines():
    return GOLDEN_BVH.splitlines()


def _line_of(prefix: str, nth: int = 0) -> int:
    """1-based number of the nth golden line whose stripped text starts with prefix."""
    hits = [k + 1 for k, ln in enumerate(_lines()) if ln.strip().startswith(prefix)]
    return hits[nth]


def _replace_line(lineno: int, new: str | None) -> str:
    lines = _lines()
    if new is None:
        del lines[lineno - 1]
    else:
        lines[lineno - 1] = new
    return "\n".join(lines) + "\n"


FIRST_FRAME = _line_of("Frame Time") + 1

MALFORMED = {
    "empty file": ("", 1, "HIERARCHY"),
    "blank file": ("\n\n  \n", 4, "HIERARCHY"),
    "truncated": ("\n".join(_lines()[:-1]) + "\n", len(_lines()) - 1, "truncated.*3 frames, found 2"),
    "cut in hierarchy": ("\n".join(_lines()[:12]) + "\n", 12, "unbalanced braces"),
    "missing MOTION": (_replace_line(_line_of("MOTION"), None), _line_of("MOTION"), "MOTION"),
    "not a number": (
        _replace_line(FIRST_FRAME + 1, _lines()[FIRST_FRAME].replace("2.00", "abc")),
        FIRST_FRAME + 1,
        "not a number",
    ),
    "nan": (_replace_line(FIRST_FRAME, _lines()[FIRST_FRAME - 1].replace("1.00", "nan")), FIRST_FRAME, "non-finite"),
    "too few values": (
        _replace_line(FIRST_FRAME + 1, _lines()[FIRST_FRAME].rsplit(" ", 1)[0]),
        FIRST_FRAME + 1,
        "14 values, expected 15",
    ),
    "too many values": (_replace_line(FIRST_FRAME, _lines()[FIRST_FRAME - 1] + " 9.99"), FIRST_FRAME, "16 values, expected 15"),
    "extra frame line": (GOLDEN_BVH + _lines()[-1] + "\n", len(_lines()) + 1, "header says 3 frames"),
    "missing closing brace": (_replace_line(len(_lines()) - 4 - 3, None), None, "unbalanced"),
    "extra closing brace": (_replace_line(_line_of("MOTION"), "}\nMOTION"), _line_of("MOTION"), "unbalanced '}'"),
    "bad channel name": (
        GOLDEN_BVH.replace("CHANNELS 3 Zrotation Yrotation Xrotation", "CHANNELS 3 Zrotation Yrotaton Xrotation"),
        _line_of("CHANNELS", 3),
        "Yrotaton",
    ),
    "channel count": (
        GOLDEN_BVH.replace("CHANNELS 3 Zrotation Yrotation", "CHANNELS 4 Zrotation Yrotation"),
        _line_of("CHANNELS", 3),
        "says 4 channels but lists 3",
    ),
    "bad offset": (
        GOLDEN_BVH.replace("OFFSET 0.000000 5.000000 0.000000", "OFFSET 0.0 five 0.0"),
        _line_of("OFFSET", 2),
        "OFFSET values must be numbers",
    ),
    "missing brace after JOINT": (
        _replace_line(_line_of("JOINT Head") + 1, ""),
        _line_of("JOINT Head") + 2,
        "expected '{' to open joint 'Head'",
    ),
    "no Frames line": (_replace_line(_line_of("Frames"), "Frames: three"), _line_of("Frames"), "Frames"),
    "zero frame time": (GOLDEN_BVH.replace("Frame Time: 0.016667", "Frame Time: 0"), _line_of("Frame Time"), "positive"),
    "end site without offset": (
        _replace_line(_line_of("OFFSET 4.0"), ""),
        _line_of("OFFSET 4.0") + 1,
        "End Site of joint 'LeftArm' has no OFFSET",
    ),
}


@pytest.mark.parametrize("case", list(MALFORMED))
def test_malformed_raises_bvh_error_naming_the_line(case, make_file):
    text, lineno, pattern = MALFORMED[case]
    path = make_file("bad.bvh", text)
    with pytest.raises(bvh.BVHError) as e:
        bvh.read(path)
    msg = str(e.value)
    assert str(path) in msg
    m = re.search(r", line (\d+): ", msg)
    assert m, msg
    if lineno is not None:
        assert int(m.group(1)) == lineno, msg
    assert re.search(pattern, msg), msg
    assert isinstance(e.value, ValueError)


def test_compensating_value_counts_are_caught():
    """One frame a value short and the next a value long: the total is right, the lines are not."""
    lines = _lines()
    a, b = lines[FIRST_FRAME - 1].split(), lines[FIRST_FRAME].split()
    lines[FIRST_FRAME - 1] = " ".join(a[:-1])
    lines[FIRST_FRAME] = " ".join(b + [a[-1]])
    with pytest.raises(bvh.BVHError, match=rf"line {FIRST_FRAME}: frame 0 has 14 values"):
        bvh.parse("\n".join(lines), source="x.bvh")


def test_line_numbers_count_blank_lines():
    lines = _lines()
    lines.insert(FIRST_FRAME - 1, "")
    lines[FIRST_FRAME + 1] = lines[FIRST_FRAME + 1].replace("2.00", "x")  # frame 1, now one line lower
    with pytest.raises(bvh.BVHError, match=rf"line {FIRST_FRAME + 2}: frame 1 holds a value that is not a number"):
        bvh.parse("\n".join(lines))


def test_missing_file_and_binary_file(tmp_path, make_file):
    with pytest.raises(FileNotFoundError, match="nope.bvh"):
        bvh.read(tmp_path / "nope.bvh")
    path = make_file("bin.bvh", b"\xff\xfe\x00\x81garbage")
    with pytest.raises(bvh.BVHError, match="bin.bvh"):
        bvh.read(path)


def test_bom_is_accepted(make_file):
    m = bvh.read(make_file("bom.bvh", "\ufeff" + GOLDEN_BVH))
    np.testing.assert_array_equal(m.values, GOLDEN_VALUES)


def test_motion_validates_its_values(golden_bvh):
    sk = bvh.read(golden_bvh).skeleton
    with pytest.raises(ValueError, match="15"):
        bvh.Motion(sk, np.zeros((2, 14)), 0.05)
    with pytest.raises(ValueError, match="frame time"):
        bvh.Motion(sk, np.zeros((2, 15)), 0.0)


# --- atomic writes ---------------------------------------------------------------------------------


def test_write_is_atomic(golden_bvh, tmp_path, monkeypatch):
    m = bvh.read(golden_bvh)
    target = tmp_path / "out" / "motion.bvh"
    bvh.write(m, target)
    before = target.read_bytes()

    def fail_half_way(self, data, *args, **kwargs):
        with open(self, "w") as f:
            f.write(data[: len(data) // 2])  # a partial file, then the disk fills up
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Path, "write_text", fail_half_way)
    m.values[:] += 1
    with pytest.raises(OSError, match="No space"):
        bvh.write(m, target)
    with pytest.raises(OSError):
        bvh.write(m, tmp_path / "out" / "new.bvh")
    monkeypatch.undo()
    assert target.read_bytes() == before  # the old file is untouched
    assert sorted(p.name for p in target.parent.iterdir()) == ["motion.bvh"]  # no partial or temp file


def test_written_file_has_normal_permissions(golden_bvh, tmp_path):
    umask = os.umask(0o022)
    os.umask(umask)
    out = bvh.write(bvh.read(golden_bvh), tmp_path / "perm.bvh")
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask


# --- the parser's steps on their own -----------------------------------------------------------------


def test_hierarchy_step_stops_after_the_root_block():
    lines = GOLDEN_BVH.splitlines()
    h, i = bvh._parse_hierarchy(["", *lines], "g")  # a leading blank line is allowed
    assert h.names == GOLDEN_NAMES and h.parents == GOLDEN_PARENTS
    assert h.channels == GOLDEN_CHANNELS and h.end_kw == "End Site"
    assert lines[i - 1] == "MOTION"  # i: the line after the ROOT block's '}' (one blank line added)


def test_motion_header_step_reads_frames_and_frame_time_and_names_lines():
    assert bvh._parse_motion_header(["}", "", "MOTION", "Frames: 3", "Frame Time: 0.05", "1"], 1, "g") == (3, "0.05", 5)
    with pytest.raises(bvh.BVHError, match=r"^g, line 3: expected 'Frame Time: <seconds>'$"):
        bvh._parse_motion_header(["MOTION", "Frames: 3", "Frame: 0.05"], 0, "g")
    with pytest.raises(bvh.BVHError, match=r"^g, line 2: unbalanced '}' after the ROOT block closed$"):
        bvh._parse_motion_header(["", "}", "MOTION"], 0, "g")


def test_frames_step_checks_the_count_and_keeps_the_precision():
    values, decimals = bvh._parse_frames(["MOTION", "1.5 2", "", "3 4.25"], 1, 2, 2, "g")
    np.testing.assert_array_equal(values, [[1.5, 2.0], [3.0, 4.25]])
    assert decimals == 2
    with pytest.raises(bvh.BVHError, match=r"^g, line 4: frame 1 has 1 values, expected 2$"):
        bvh._parse_frames(["MOTION", "1.5 2", "", "3"], 1, 2, 2, "g")
