"""cgvu.corpus.seg: SeG takes + synthesized speech -> a GENEA-layout corpus.

Reads the SeG release by path (conftest ``seg_dir``; skipped when the shared data is not there). The
small build uses 6 real takes, the real espeak-ng voices and the real aligner.
"""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import soundfile as sf

from cgvu import bvh
from cgvu.corpus import seg
from cgvu.corpus.genea import read_corpus
from cgvu.skeleton import motion_to_pose
from cgvu.speech import tts
from cgvu.speech.words import read_genea_json, tokenize

FPS = 60
SMALL_TAKES = [
    "ARMS_RAISE_V_SHAPE-1.bvh",
    "ARMS_RAISE_V_SHAPE-2.bvh",
    "ARMS_RAISE_V_SHAPE-3.bvh",
    "ARMS_RAISE_V_SHAPE-4.bvh",
    "ARMS_FOLD-1.bvh",
    "FOREFINGER_RAISE.bvh",
]


@pytest.fixture(scope="module")
def seg_root(seg_dir) -> Path:  # conftest: the unpacked release, skipped without the shared data
    return seg_dir


@pytest.fixture(scope="module")
def sheet(seg_root):
    return seg.read_sheet(seg_root / "SeG_list.xlsx")


@pytest.fixture(scope="module")
def all_takes(seg_root):
    return sorted(p.name for p in (seg_root / "bvh").glob("*.bvh"))


@pytest.fixture(scope="module")
def mapping(all_takes, sheet):
    m, unmapped = seg.map_takes(all_takes, sheet)
    assert unmapped == []
    return m


# ---------------------------------------------------------------- names and sheet


def test_take_names_and_label_keys():
    assert seg.parse_take_name("ARM_RAISE_HIGH_LEVEL-2.bvh") == ("ARMRAISEHIGHLEVEL", 2)
    assert seg.label_key("ARM RAISE HIGH-LEVEL [1]") == "ARMRAISEHIGHLEVEL"
    assert seg.parse_take_name("FOREFINGER_RAISE.bvh") == ("FOREFINGERRAISE", 0)
    assert seg.parse_take_name("FOREFINGER_AND_MIDDLE_FINGERSMOKE-1.bvh")[0] == seg.label_key(
        "FOREFINGER-AND-MIDDLE-FINGER'SMOKE' [1]"
    )
    assert seg.parse_take_name("HAND_V_SIGN-12")[1] == 12


def test_clean_sentence():
    assert seg.clean_sentence("Don\u2019t go. [1]") == "Don't go."
    assert seg.clean_sentence("I teased, 'Bang! Caught you, didn\u2019t I?") == "I teased, Bang! Caught you, didn't I?"
    assert seg.clean_sentence('"We can do it."') == "We can do it."
    assert seg.clean_sentence("It's over.'") == "It's over."
    assert seg.clean_sentence("1. First one.\n2. Second one.") == "First one."
    assert seg.clean_sentence("on his PlayStation 5.") == "on his PlayStation five."
    assert seg.clean_sentence("We need 42 copies") == "We need forty-two copies"
    with pytest.raises(ValueError):
        seg.clean_sentence("  \n ")


def test_sheet_rows(sheet):
    assert len(sheet) == 208
    assert sheet[0].row == seg.HEADER_ROW + 1
    assert len({r.key for r in sheet}) == 208
    for r in sheet:
        assert r.sentence and "[" not in r.sentence and '"' not in r.sentence
        assert not r.sentence.startswith("'") and not r.sentence.endswith("'")


def test_all_544_takes_map_to_their_row(all_takes, mapping, sheet):
    assert len(all_takes) == 544
    assert len(mapping) == 544
    per_label = Counter(r.key for r in mapping.values())
    assert len(per_label) == 208  # every sheet row has at least one take
    assert per_label["FOREFINGERPOINT"] == 20
    assert sum(1 for n in per_label.values() if n == 1) == 35
    assert mapping["FOREFINGER_RAISE.bvh"].label.startswith("FOREFINGER RAISE")
    assert mapping["FOREFINGER_AND_MIDDLE_FINGERSMOKE-1.bvh"].label == "FOREFINGER-AND-MIDDLE-FINGER'SMOKE' [1]"
    assert mapping["ARM_RAISE_HIGH_LEVEL-2.bvh"].label == "ARM RAISE HIGH-LEVEL [1]"
    assert seg.TAKE_EXCEPTIONS == {}  # the normalisation alone suffices for this release


# ---------------------------------------------------------------- split and voices


def test_split_rule(mapping):
    sp = seg.split_takes(mapping)
    assert {k: len(v) for k, v in sp.items()} == {"train": 414, "val": 39, "test": 91}
    all_split = sp["train"] + sp["val"] + sp["test"]
    assert sorted(all_split) == sorted(mapping) and len(set(all_split)) == 544
    per_label: dict[str, list[str]] = {}
    for n, r in mapping.items():
        per_label.setdefault(r.key, []).append(n)
    train_labels = {mapping[t].key for t in sp["train"]}
    assert train_labels == set(per_label)  # every gesture type is trained on
    for key, takes in per_label.items():
        takes = sorted(takes, key=lambda n: (seg.parse_take_name(n)[1], n))
        assert (takes[-1] in sp["test"]) == (len(takes) >= 3)
        assert (len(takes) >= 4) == (takes[-2] in sp["val"] if len(takes) >= 2 else False)
    assert seg.split_takes(dict(reversed(list(mapping.items())))) == sp  # order-independent


def test_voice_plan(mapping):
    sp = seg.split_takes(mapping)
    plan = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0)
    assert plan == seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0)
    assert plan != seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=1)
    by_split = {s: [p for p in plan if p[0] == s] for s in seg.SPLIT_NAMES}
    train_takes = {t for _, t, _, _ in by_split["train"]}
    assert not train_takes & set(sp["test"]) and not train_takes & set(sp["val"])
    assert all(v == tts.TEST_VOICE for *_, v in by_split["test"])
    assert all(v in tts.TRAIN_VOICES for *_, v in by_split["val"] + by_split["train"])
    assert tts.TEST_VOICE not in tts.TRAIN_VOICES
    for take in sp["train"]:
        voices = [v for s, t, _, v in by_split["train"] if t == take]
        assert len(voices) >= 2
        assert len({v.name for v in voices}) >= 2
        assert voices[0].rate_wpm != voices[1].rate_wpm and voices[0].pitch != voices[1].pitch
    assert len({v.name for *_, v in by_split["train"]}) == len(tts.TRAIN_VOICES)  # all voices used
    with pytest.raises(ValueError, match="test voice"):
        seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TRAIN_VOICES[0])


def test_a_held_out_validation_voice_changes_only_the_validation_plan(mapping):
    sp = seg.split_takes(mapping)
    plan = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0)
    held = tts.Voice("en-gb-x-rp+m4", rate_wpm=165, pitch=40)
    other = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0, val_voice=held)
    assert [p for p in other if p[0] != "val"] == [p for p in plan if p[0] != "val"]
    vals = [p for p in other if p[0] == "val"]
    assert len(vals) == len(sp["val"]) > 0 and all(v == held for *_, v in vals)
    assert [p[:3] for p in vals] == [p[:3] for p in plan if p[0] == "val"]
    with pytest.raises(ValueError, match="validation voice"):
        seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, val_voice=tts.Voice(tts.TRAIN_VOICES[1].name, 100, 20))
    with pytest.raises(ValueError, match="not be the test voice"):
        seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, val_voice=tts.TEST_VOICE)


def test_validation_passes_add_voices_to_the_validation_takes_only(mapping):
    """val_passes = 3: every validation take spoken by 3 distinct train voices, the first the
    one-pass plan's; the train and test plan as they were; with a held-out voice it is refused."""
    sp = seg.split_takes(mapping)
    plan = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0)
    three = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0, val_passes=3)
    assert [p for p in three if p[0] != "val"] == [p for p in plan if p[0] != "val"]
    vals = [p for p in three if p[0] == "val"]
    assert len(vals) == 3 * len(sp["val"]) > 0
    first = {t: v for s, t, _, v in plan if s == "val"}
    for take in sp["val"]:
        mine = [(p, v) for s, t, p, v in vals if t == take]
        assert [p for p, _ in mine] == [0, 1, 2] and mine[0][1] == first[take]
        assert len({v for _, v in mine}) == 3 and all(v in tts.TRAIN_VOICES for _, v in mine)
    with pytest.raises(ValueError, match="val_passes"):
        seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, val_passes=0)
    with pytest.raises(ValueError, match="train voices"):
        seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, val_passes=2, val_voice=tts.Voice("en-gb-x-rp+m4", 165, 40))


def test_voices_by_label_give_a_label_s_train_takes_one_voice_a_pass(mapping):
    """labels given: every train take of a label speaks with the same voice in each pass (two
    distinct ones over the passes), labels draw apart; validation and test as without."""
    sp = seg.split_takes(mapping)
    labels = {t: r.key for t, r in mapping.items()}
    plan = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0)
    shared = seg.plan_voices(sp, tts.TRAIN_VOICES, tts.TEST_VOICE, seed=0, labels=labels)
    assert [p for p in shared if p[0] != "train"] == [p for p in plan if p[0] != "train"]
    assert [p[:3] for p in shared if p[0] == "train"] == [p[:3] for p in plan if p[0] == "train"]
    voices = {t: [v for s, tk, _, v in shared if s == "train" and tk == t] for t in sp["train"]}
    by_label: dict[str, set] = {}
    for t, vs in voices.items():
        assert len(vs) == seg.TRAIN_PASSES and len(set(vs)) == len(vs)
        by_label.setdefault(labels[t], set()).add(tuple(vs))
    assert all(len(v) == 1 for v in by_label.values())
    assert len({v for vs in by_label.values() for v in vs}) > 1  # not one voice pair for every label
    several = [k for k in by_label if sum(labels[t] == k for t in sp["train"]) >= 2]
    assert several, "the fixture needs a label with two train takes"
    own = {t: [v for s, tk, _, v in plan if s == "train" and tk == t] for t in sp["train"]}
    assert any(len({tuple(own[t]) for t in sp["train"] if labels[t] == k}) > 1 for k in several)
    assert seg._labels_sharing_speech(shared, sp) == len(several)
    assert seg._labels_sharing_speech(plan, sp) < len(several)


# ---------------------------------------------------------------- timing and transitions


def test_place_speech():
    # 240-frame take (4 s), active part frames 60..179 (centre 2.0 s): a 1 s sentence is centred
    assert seg.place_speech(240, (60, 179), 1.0) == (0, 0, pytest.approx(1.5))
    # active near the start: clamped to the segment start
    assert seg.place_speech(240, (0, 11), 2.0) == (0, 0, 0.0)
    # active near the end: clamped so the speech ends with the segment
    b, a, s = seg.place_speech(240, (228, 239), 2.0)
    assert (b, a) == (0, 0) and s == pytest.approx(2.0)
    # sentence longer than the take: held frames, split so the centres coincide
    b, a, s = seg.place_speech(120, (30, 89), 3.0)  # 2 s take, centre 1 s -> 30 frames each side
    assert (b, a) == (30, 30) and s == pytest.approx(0.0)
    b, a, s = seg.place_speech(120, (0, 29), 3.0)  # centre 0.25 s: needs 75 before, has 60 in all
    assert (b, a) == (60, 0) and s == pytest.approx(0.0)
    assert (b + a + 120) / FPS >= 3.0


def test_active_part_of_real_takes(seg_root):
    for name in ("ARMS_FOLD-1.bvh", "ARMS_RAISE_V_SHAPE-1.bvh"):
        m = bvh.read(seg_root / "bvh" / name)
        a, b = seg.active_part(m)
        assert 0 < a < b < m.n_frames - 1  # rest pose at both ends is not active
        assert (b - a) / FPS > 0.5


def test_transition_is_a_smooth_slerp(seg_root):
    from scipy.spatial.transform import Rotation

    m = bvh.read(seg_root / "bvh" / "ARMS_FOLD-1.bvh")
    prev, nxt = m.values[0], m.values[m.n_frames // 2]
    gap = seg.transition(prev, nxt, 24, m.skeleton)
    assert gap.shape == (24, m.skeleton.n_channels)
    seq = np.concatenate([prev[None], gap, nxt[None]])
    mm = bvh.Motion(m.skeleton, seq, m.frame_time)
    _, rot = motion_to_pose(mm)
    rel = np.einsum("tjba,tjbc->tjac", rot[:-1], rot[1:])
    steps = np.degrees(np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1, 1)))
    total = np.degrees(np.linalg.norm((Rotation.from_matrix(rot[0]).inv() * Rotation.from_matrix(rot[-1])).as_rotvec(), axis=-1))
    assert np.all(steps.sum(axis=0) <= total + 1e-6 + 1e-3 * total)  # a geodesic: no detour
    assert np.all(steps.max(axis=0) <= 1.6 * total / 25 + 1e-6)  # smoothstep peak speed = 1.5 x mean


# ---------------------------------------------------------------- a small real build


def _rotation_steps(motion: bvh.Motion) -> np.ndarray:
    _, rot = motion_to_pose(motion)
    rel = np.einsum("tjba,tjbc->tjac", rot[:-1], rot[1:])
    return np.degrees(np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1, 1)))  # (T-1, J)


@pytest.fixture(scope="module")
def small(seg_root, tmp_path_factory):
    out = tmp_path_factory.mktemp("segc") / "corpus"
    report = seg.build_seg_corpus(seg_root, out, takes=SMALL_TAKES, recording_s=15, progress=False, workers=1)
    return out, report


def test_small_build_is_a_genea_corpus(small):
    out, report = small
    c = read_corpus(out)
    splits = json.loads((out / "splits.json").read_text())
    assert c.splits == splits
    assert all(s.startswith("TestSeq") for s in splits["test"]) and splits["test"]
    assert all(s.startswith("Recording_") for s in splits["train"] + splits["val"]) and splits["val"]
    assert report["takes_mapped"] == 6 and report["unmapped_takes"] == []
    assert report["splits"]["test"]["takes"] == 1 and report["splits"]["val"]["takes"] == 1
    assert report["splits"]["train"]["segments"] == 2 * 4
    assert not list(out.parent.glob(".corpus.*"))  # the temporary folder was renamed away
    for r in c.recordings:
        m = bvh.read(r.motion)
        info = sf.info(r.audio)
        assert info.samplerate == 16000 and info.channels == 1
        assert abs(m.n_frames / FPS - info.frames / info.samplerate) <= 1 / FPS
        assert m.skeleton.n_joints == 51 and m.fps == pytest.approx(FPS, abs=0.01)
        words = read_genea_json(r.transcript)
        assert words and words[0].start_s >= 0 and words[-1].end_s <= info.frames / info.samplerate + 1e-3


def test_small_build_manifest_matches_files(small):
    out, report = small
    manifest = json.loads((out / "manifest.json").read_text())
    assert len(manifest) == sum(v["segments"] for v in report["splits"].values())
    splits = json.loads((out / "splits.json").read_text())
    stem_split = {s: k for k, v in splits.items() for s in v}
    for stem, split in stem_split.items():
        entries = [e for e in manifest if e["recording"] == stem]
        assert entries and all(e["split"] == split for e in entries)
        y, sr = sf.read(out / "Audio" / f"{stem}.wav")
        dur = len(y) / sr
        speech = np.zeros(len(y), bool)
        prev_end = 0.0
        for e in entries:
            assert prev_end <= e["start_s"] < e["end_s"] <= dur + 1e-3
            assert e["start_s"] <= e["speech_start_s"] < e["speech_end_s"] <= e["end_s"] + 1e-3
            assert e["start_s"] <= e["active_start_s"] < e["active_end_s"] <= e["end_s"] + 1e-3
            assert e["alignment"] in ("aligned", "estimated")
            assert e["take"] in SMALL_TAKES and e["sheet_row"] > seg.HEADER_ROW
            assert e["voice"] in {v.name for v in tts.TRAIN_VOICES + (tts.TEST_VOICE,)}
            assert (e["voice"] == tts.TEST_VOICE.name) == (split == "test")
            prev_end = e["end_s"]
            a, b = int(e["speech_start_s"] * sr), int(e["speech_end_s"] * sr)
            assert np.abs(y[a:b]).max() > 0.05  # the sentence is where the manifest says
            speech[a:b] = True
        assert np.abs(y[~speech]).max() < 1e-3  # silence elsewhere (pauses, the take's rest)
        words = read_genea_json(out / "Transcripts" / f"{stem}.json")
        n_words = sum(len(tokenize(e["sentence"])) for e in entries)
        assert len(words) == n_words
        for w in words:  # each word lies inside some sentence's speech window
            assert any(e["speech_start_s"] - 0.02 <= w.start_s and w.end_s <= e["speech_end_s"] + 0.02 for e in entries)
    assert report["clips"] >= 1 and 0.0 <= report["alignment_success_rate"] <= 1.0
    assert report["segments_aligned"] + report["segments_estimated"] == len(manifest)


def test_small_build_transitions_are_smooth(small):
    out, _ = small
    manifest = json.loads((out / "manifest.json").read_text())
    for path in sorted((out / "Motion").glob("*.bvh")):
        m = bvh.read(path)
        steps = _rotation_steps(m).max(axis=1)  # (T-1,) largest joint rotation change per frame
        entries = [e for e in manifest if e["recording"] == path.stem]
        inside = np.zeros(len(steps), bool)
        for e in entries:
            inside[round(e["start_s"] * FPS) : round(e["end_s"] * FPS) - 1] = True
        if inside.all():
            continue
        within = np.percentile(steps[inside], 99)
        assert steps[~inside].max() <= 3 * within, path.stem
        hips = m.values[:, [0, 2]]  # horizontal root position: continuous across takes
        assert np.abs(np.diff(hips, axis=0)).max() < 2.0


def test_a_neural_test_voice_changes_only_the_test_split(small, seg_root, tmp_path):
    """--test-voice piper:joe: the test recordings speak with the neural voice (aligned, in the
    manifest and report), train and validation are byte for byte the default build's."""
    out, _ = small
    other = tmp_path / "neural"
    voice = tts.NeuralVoice()
    report = seg.build_seg_corpus(seg_root, other, takes=SMALL_TAKES, recording_s=15, progress=False, workers=1, test_voice=voice)
    assert report["test_voice"] == {"name": "piper:joe", "length_scale": 1.0}
    splits = json.loads((out / "splits.json").read_text())
    assert json.loads((other / "splits.json").read_text()) == splits
    for stem in splits["train"] + splits["val"]:
        for rel in (f"Audio/{stem}.wav", f"Motion/{stem}.bvh", f"Transcripts/{stem}.json"):
            assert (other / rel).read_bytes() == (out / rel).read_bytes(), rel
    manifest = json.loads((other / "manifest.json").read_text())
    tests = [e for e in manifest if e["split"] == "test"]
    assert tests and all(e["voice"] == "piper:joe" and e["alignment"] == "aligned" for e in tests)
    for stem in splits["test"]:
        assert (other / f"Audio/{stem}.wav").read_bytes() != (out / f"Audio/{stem}.wav").read_bytes()


def test_voices_by_label_give_two_takes_of_a_label_one_speech(small, seg_root, tmp_path):
    """voices_by="label": the two train takes of ARMS_RAISE_V_SHAPE say the sentence in the same
    voice in each pass, sample for sample the same speech; validation and test are byte for byte
    the default build's, and the report counts the label."""
    out, default_report = small
    other = tmp_path / "by_label"
    report = seg.build_seg_corpus(
        seg_root, other, takes=SMALL_TAKES, recording_s=15, progress=False, workers=1, voices_by="label"
    )
    assert report["voices_by"] == "label" and default_report["voices_by"] == "take"
    assert report["train_labels_with_one_speech_for_several_takes"] == 1
    splits = json.loads((out / "splits.json").read_text())
    for stem in splits["val"] + splits["test"]:
        for rel in (f"Audio/{stem}.wav", f"Motion/{stem}.bvh", f"Transcripts/{stem}.json"):
            assert (other / rel).read_bytes() == (out / rel).read_bytes(), rel
    entries = [e for e in json.loads((other / "manifest.json").read_text()) if e["split"] == "train"]
    for p in range(seg.TRAIN_PASSES):
        pair = [e for e in entries if e["pass"] == p and e["take"].startswith("ARMS_RAISE_V_SHAPE")]
        assert sorted(e["take"] for e in pair) == ["ARMS_RAISE_V_SHAPE-1.bvh", "ARMS_RAISE_V_SHAPE-2.bvh"]
        assert len({(e["voice"], e["rate_wpm"], e["pitch"]) for e in pair}) == 1
        clips = []
        for e in pair:
            y, sr = sf.read(other / "Audio" / f"{e['recording']}.wav", dtype="int16")
            a = round(e["speech_start_s"] * sr)
            clips.append(y[a : a + round((e["speech_end_s"] - e["speech_start_s"]) * sr) - 1])
        n = min(len(c) for c in clips) - 8  # the manifest's times are rounded to 0.1 ms: within 2 samples
        assert n > sr and any(np.array_equal(clips[0][k : k + n], clips[1][4 : 4 + n]) for k in range(9))
    default = [e for e in json.loads((out / "manifest.json").read_text()) if e["take"].startswith("ARMS_RAISE_V_SHAPE-")]
    assert len({(e["voice"], e["rate_wpm"], e["pitch"]) for e in default if e["split"] == "train"}) > seg.TRAIN_PASSES


def test_warp_take_lays_the_active_part_where_asked(seg_root, mapping):
    """warp_take onto the take's own length and active part gives the take back; onto another
    length, its active part's first and last frames land on the frames asked for, and the joint
    rotations between are geodesic steps (no frame jumps)."""
    name = "ARMS_RAISE_V_SHAPE-2.bvh"
    take = seg.load_take(seg_root / "bvh" / name, mapping[name])
    same = seg.warp_take(take, take.n_frames, take.active)
    assert np.allclose(same, take.motion.values, atol=1e-9)
    n, active = take.n_frames + 61, (take.active[0] + 40, take.active[1] + 50)
    v = seg.warp_take(take, n, active)
    assert v.shape == (n, take.motion.skeleton.n_channels)
    _, own = motion_to_pose(take.motion)
    _, warped = motion_to_pose(bvh.Motion(take.motion.skeleton, v, take.motion.frame_time))
    for src, dst in ((0, 0), (take.active[0], active[0]), (take.active[1], active[1]), (take.n_frames - 1, n - 1)):
        assert np.allclose(warped[dst], own[src], atol=1e-9), (src, dst)
    steps = _rotation_steps(bvh.Motion(take.motion.skeleton, v, take.motion.frame_time)).max(axis=1)
    assert steps.max() <= _rotation_steps(take.motion).max() + 1e-6  # a slower playback: no larger step
    assert np.abs(np.diff(v, axis=0)).max() < 180  # Euler channels unwrapped along time


def test_takes_per_speech_render_the_same_speech_with_the_label_s_other_take(small, seg_root, tmp_path):
    """takes_per_speech=2: each train recording is followed by a render with the same audio and
    words, byte for byte, where the two ARMS_RAISE_V_SHAPE train takes trade places (warped onto
    each other's segment) and a label with one train take keeps it; validation and test are the
    default build's content (renumbered), and the report says how far the warp went."""
    out, default_report = small
    other = tmp_path / "tp2"
    report = seg.build_seg_corpus(
        seg_root, other, takes=SMALL_TAKES, recording_s=15, progress=False, workers=1, takes_per_speech=2
    )
    assert report["takes_per_speech"] == 2 and default_report["takes_per_speech"] == 1
    assert report["splits"]["train"]["segments"] == 2 * default_report["splits"]["train"]["segments"]
    assert report["performers"] == 2 * seg.TRAIN_PASSES  # the two V-shape takes, in each pass
    assert 0.5 < report["performer_speed_range"][0] <= report["performer_speed_range"][1] < 2
    splits, base = json.loads((other / "splits.json").read_text()), json.loads((out / "splits.json").read_text())
    assert len(splits["train"]) == 2 * len(base["train"]) and len(splits["val"]) == len(base["val"])
    for mine, theirs in zip(splits["val"] + splits["test"], base["val"] + base["test"]):
        for sub, ext in (("Audio", "wav"), ("Motion", "bvh"), ("Transcripts", "json")):
            assert (other / sub / f"{mine}.{ext}").read_bytes() == (out / sub / f"{theirs}.{ext}").read_bytes()
    manifest = json.loads((other / "manifest.json").read_text())
    for first, second in zip(splits["train"][::2], splits["train"][1::2]):
        assert (other / f"Audio/{first}.wav").read_bytes() == (other / f"Audio/{second}.wav").read_bytes()
        assert (other / f"Transcripts/{first}.json").read_bytes() == (other / f"Transcripts/{second}.json").read_bytes()
        a = [e for e in manifest if e["recording"] == first]
        b = [e for e in manifest if e["recording"] == second]
        assert [e["performance"] for e in a + b] == [0] * len(a) + [1] * len(b)
        assert [e["speech_take"] for e in a] == [e["speech_take"] for e in b] == [e["take"] for e in a]
        drop = ("recording", "take", "performance")
        assert [{k: v for k, v in e.items() if k not in drop} for e in a] == [
            {k: v for k, v in e.items() if k not in drop} for e in b
        ]
        for ea, eb in zip(a, b):
            if ea["take"].startswith("ARMS_RAISE_V_SHAPE"):
                assert {ea["take"], eb["take"]} == {"ARMS_RAISE_V_SHAPE-1.bvh", "ARMS_RAISE_V_SHAPE-2.bvh"}
            else:
                assert eb["take"] == ea["take"]
        ma, mb = bvh.read(other / f"Motion/{first}.bvh"), bvh.read(other / f"Motion/{second}.bvh")
        assert ma.n_frames == mb.n_frames and not np.allclose(ma.values, mb.values)
        steps = _rotation_steps(mb).max(axis=1)
        assert steps.max() <= 3 * np.percentile(_rotation_steps(ma).max(axis=1), 99.9)  # no jump where takes meet


def test_refuses_to_overwrite(small, seg_root):
    out, _ = small
    with pytest.raises(FileExistsError, match="overwrite"):
        seg.build_seg_corpus(seg_root, out, takes=SMALL_TAKES[:1], progress=False, workers=1)


def test_a_release_without_takes_says_what_is_missing(seg_root, tmp_path):
    """An empty bvh/ folder, or takes whose names match no row of the sheet: an error naming the
    folder and the sheet (it was "min() iterable argument is empty"); nothing is written."""
    fake = tmp_path / "seg"
    (fake / "bvh").mkdir(parents=True)
    (fake / "SeG_list.xlsx").symlink_to(seg_root / "SeG_list.xlsx")
    with pytest.raises(FileNotFoundError, match=r"bvh: no \.bvh file"):
        seg.build_seg_corpus(fake, tmp_path / "c1", progress=False, workers=1)
    (fake / "bvh" / "my_take.bvh").write_text("HIERARCHY")
    with pytest.raises(ValueError, match="none of the 1 take.*SeG_list.xlsx"):
        seg.build_seg_corpus(fake, tmp_path / "c2", progress=False, workers=1)
    assert not (tmp_path / "c1").exists() and not (tmp_path / "c2").exists()


def test_failed_build_leaves_nothing(seg_root, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(seg, "render_recording", boom)
    out = tmp_path / "corpus"
    with pytest.raises(RuntimeError, match="disk full"):
        seg.build_seg_corpus(seg_root, out, takes=SMALL_TAKES[4:], progress=False, workers=1)
    assert list(tmp_path.iterdir()) == []


def test_pool_gives_the_same_corpus(seg_root, tmp_path):
    """Two spawned workers and one in-process loop build byte-identical corpora."""
    takes = ["ARMS_FOLD-1.bvh", "ARMS_FOLD-2.bvh", "ARMS_AKIMBO-1.bvh"]
    kw = dict(takes=takes, recording_s=10, progress=False, train_passes=3)
    r1 = seg.build_seg_corpus(seg_root, tmp_path / "one", workers=1, **kw)
    r2 = seg.build_seg_corpus(seg_root, tmp_path / "two", workers=2, **kw)
    assert r1["clips"] >= 8
    for rel in ["manifest.json", "splits.json"] + [
        f"{d}/{p.name}" for d in ("Audio", "Motion", "Transcripts") for p in sorted((tmp_path / "one" / d).iterdir())
    ]:
        assert (tmp_path / "one" / rel).read_bytes() == (tmp_path / "two" / rel).read_bytes(), rel
    drop = ("out_dir", "build_time_s", "workers")
    assert {k: v for k, v in r1.items() if k not in drop} == {k: v for k, v in r2.items() if k not in drop}


def test_clip_alignment_does_not_depend_on_earlier_clips(sheet):
    """The aligner's decoder lives on in a worker: a clip must align the same after any other clips."""
    voice = tts.TRAIN_VOICES[1]
    sentences = sorted({r.sentence for r in sheet})
    clip = (next(s for s in sentences if s.startswith("As she listened")), voice)
    first = seg._speech_job(clip)
    for s in sentences[:6]:
        seg._speech_job((s, tts.TRAIN_VOICES[0]))
    again = seg._speech_job(clip)
    assert np.array_equal(first[0], again[0])
    assert (first[1], first[2]) == (again[1], again[2])


def _stand_in_segments(split_passes: dict[str, list[int]]) -> dict:
    """Stand-in segments (a take name and a frame count) per split and pass, for the planner."""
    from types import SimpleNamespace

    return {
        s: [
            [SimpleNamespace(take=SimpleNamespace(name=f"{s}{p}-{k}"), n_frames=60 + 7 * k) for k in range(n)]
            for p, n in enumerate(passes)
        ]
        for s, passes in split_passes.items()
    }


def test_recording_plan_orders_names_and_chunks_every_segment_once():
    per_split = _stand_in_segments({"train": [6, 6], "val": [3], "test": [5]})
    recs = seg._plan_recordings(per_split, seed=0, recording_s=12.0)
    assert [r.split for r in recs] == sorted((r.split for r in recs), key=seg.SPLIT_NAMES.index)
    other = [r.stem for r in recs if r.split != "test"]
    assert other == [f"Recording_{k:03d}" for k in range(1, len(other) + 1)]  # numbered on over train and val
    assert [r.stem for r in recs if r.split == "test"] == [
        f"TestSeq{k:03d}" for k in range(1, 1 + sum(r.split == "test" for r in recs))
    ]
    placed = Counter(sg.take.name for r in recs for sg in r.segments)
    assert placed == Counter(sg.take.name for passes in per_split.values() for segs in passes for sg in segs)
    for r in recs:
        assert r.pauses_s[0] == 0.0 and len(r.pauses_s) == len(r.segments)
        assert all(p * seg.SEG_FPS == round(p * seg.SEG_FPS) for p in r.pauses_s)  # whole frames
    train = [sg.take.name for r in recs if r.split == "train" for sg in r.segments]
    assert {n[:6] for n in train[:6]} == {"train0"}  # pass 0 before pass 1
    again = seg._plan_recordings(per_split, seed=0, recording_s=12.0)
    assert [[sg.take.name for sg in r.segments] for r in again] == [[sg.take.name for sg in r.segments] for r in recs]
    other_seed = seg._plan_recordings(per_split, seed=1, recording_s=12.0)
    assert [sg.take.name for r in other_seed for sg in r.segments] != [sg.take.name for r in recs for sg in r.segments]


def test_build_settings_checks_the_recording_length_the_voice_plan_and_the_workers():
    s = seg._build_settings("a", "b", 3, 30.0, 2, 1, None, False, tts.TEST_VOICE, None, "take")
    assert s.seg_dir == Path("a") and s.workers >= 1 and s.seed == 3 and s.voices_by == "take"
    with pytest.raises(ValueError, match="recording_s must be positive"):
        seg._build_settings("a", "b", 0, 0.0, 2, 1, 1, False, tts.TEST_VOICE, None, "take")
    with pytest.raises(ValueError, match="voices_by must be one of take, label"):
        seg._build_settings("a", "b", 0, 30.0, 2, 1, 1, False, tts.TEST_VOICE, None, "voice")
    with pytest.raises(ValueError, match="takes_per_speech must be a whole number >= 1"):
        seg._build_settings("a", "b", 0, 30.0, 2, 1, 1, False, tts.TEST_VOICE, None, "take", 0)
