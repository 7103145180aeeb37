"""cgvu.eval.evaluate on the tiny corpus: report files, reference values of N / M / static, determinism,
the N == M 'cannot judge' detection, the semantic classifier, missing manifest and bad input."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from cgvu.eval import classifier, spec
from cgvu.eval import evaluate as E

SPLITS = {"train": [f"Recording_{k:03d}" for k in range(1, 7)], "val": [], "test": ["Recording_007", "Recording_008"]}
MOTION_ONLY = (
    "jerk",
    "jerk_ratio",
    "acceleration",
    "acceleration_ratio",
    "hellinger_wrists",
    "hellinger_upper_body",
    "fgd_w30",
    "fgd_w60",
    "motion_beat_rate",
    "l1_diversity",
)
VARIETY = ("segment_sample_distance", "take_distance", "sample_take_ratio", "best_of_s_distance", "mean_of_s_distance")


def _copy_corpus(src: Path, dst: Path, splits: dict | None, manifest: list | None) -> Path:
    """A copy of the tiny corpus (with its feature cache, so nothing is recomputed) with new splits
    and, optionally, a manifest.json."""
    shutil.copytree(src, dst)
    if splits is not None:
        (dst / "splits.json").write_text(json.dumps(splits))
    if manifest is not None:
        (dst / "manifest.json").write_text(json.dumps(manifest))
    return dst


def _halves_manifest(corpus: Path) -> list[dict]:
    """Two labelled segments per recording: its first and its second half."""
    import soundfile as sf

    rows = []
    for wav in sorted((corpus / "Audio").glob("*.wav")):
        d = sf.info(wav).duration
        rows += [
            {"recording": wav.stem, "start_s": 0.0, "end_s": d / 2, "label": "first half"},
            {"recording": wav.stem, "start_s": d / 2, "end_s": d - 0.1, "label": "second half"},
        ]
    return rows


@pytest.fixture(scope="module")
def eval_corpus(tiny_corpus, tiny_features, tmp_path_factory) -> Path:
    """The tiny corpus with two test recordings (M needs two) and a synthetic manifest."""
    return _copy_corpus(tiny_corpus, tmp_path_factory.mktemp("eval") / "corpus", SPLITS, _halves_manifest(tiny_corpus))


def _run(corpus, model, out, **kw):
    kw = {"samples": 2, "seed": 0, "quick": True, "progress": False, "ablations": {"same_model": model}} | kw
    return E.evaluate(corpus, out, checkpoint=model, **kw)


@pytest.fixture(scope="module")
def run1(eval_corpus, tiny_model, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval_out") / "run1"
    return _run(eval_corpus, tiny_model, out), out


def _metrics(report: dict, name: str) -> dict:
    return next(c for c in report["conditions"] if c["name"] == name)["metrics"]


def test_report_files_conditions_metrics_and_counts(run1):
    report, out = run1
    for f in ("report.json", "report.md", "timings.json", "speed_histograms.png", "metrics.png"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    assert json.loads((out / "report.json").read_text()) == report
    assert [c["name"] for c in report["conditions"]] == ["N", "M", "static", "model", "same_model"]
    assert [c["draws"] for c in report["conditions"]] == [1, 1, 2, 2, 2]
    for cond in report["conditions"]:
        assert set(cond["metrics"]) == set(spec.METRIC_KEYS)
        undefined = {"pairwise_diversity", "label_variety"}  # need 2 draws
        if cond["name"] in ("N", "M"):  # one natural take per speech; the natural reference is N's
            undefined |= set(VARIETY) - ({"take_distance"} if cond["name"] == "N" else set())
        else:
            undefined.add("take_distance")
        defined = [k for k in spec.METRIC_KEYS if k not in undefined]
        assert all(cond["metrics"][k] is not None for k in defined), cond["name"]
        assert all(cond["metrics"][k] is None for k in undefined - {"pairwise_diversity", "label_variety"}), cond["name"]
    c = report["counts"]
    assert c["recordings"] == 2 and report["recordings"] == ["Recording_007", "Recording_008"]
    assert c["frames"] > 100 and c["onsets"] > 0 and c["segments"] == 4
    assert c["fgd_windows"]["30"] >= 2 and c["fgd_windows"]["60"] >= 2
    md = (out / "report.md").read_text()
    table = [ln for ln in md.splitlines() if ln.startswith("| ")]
    assert len(table) == 1 + 5  # header + one row per condition
    for m in spec.METRICS:
        assert m.header in table[0]
    assert f"{c['recordings']} recordings, {c['frames']} frames" in md
    assert "4 labelled segments" in md
    t = json.loads((out / "timings.json").read_text())["timings_s"]
    # the stages are timed one after another inside the total: their sum cannot exceed it
    stages = ("data", "generation", "fgd_encoders", "classifier", "metrics")
    assert set(stages) <= set(t) and sum(t[k] for k in stages) <= t["total"] + 0.01
    assert all(f"{k} {t[k]:.1f} s" in md for k in stages)  # and report.md says so


def test_natural_motion_is_its_own_reference(run1):
    n = _metrics(run1[0], "N")
    assert n["jerk_ratio"] == 1.0 and n["acceleration_ratio"] == 1.0
    assert n["hellinger_wrists"] == pytest.approx(0.0, abs=1e-6)
    assert n["hellinger_upper_body"] == pytest.approx(0.0, abs=1e-6)
    assert n["fgd_w30"] == pytest.approx(0.0, abs=1e-3) and n["fgd_w60"] == pytest.approx(0.0, abs=1e-3)
    assert n["pairwise_diversity"] is None  # one natural take per speech
    assert n["jerk"] > 100 and n["l1_diversity"] > 0.5 and n["motion_beat_rate"] > 0.05


def test_static_pose_has_no_motion_and_no_diversity(run1):
    s, n = _metrics(run1[0], "static"), _metrics(run1[0], "N")
    assert s["jerk"] == pytest.approx(0.0, abs=1e-6) and s["acceleration"] == pytest.approx(0.0, abs=1e-6)
    assert s["pairwise_diversity"] == 0.0 and s["l1_diversity"] == pytest.approx(0.0, abs=1e-9)
    assert s["beat_consistency"] == 0.0 and s["motion_beat_rate"] == 0.0  # no motion beats at all
    assert s["hellinger_wrists"] > 0.5  # every frame in the zero-speed bin
    assert s["fgd_w30"] > n["fgd_w30"]


def test_model_samples_differ(run1):
    m = _metrics(run1[0], "model")
    assert m["pairwise_diversity"] > 0
    assert m == _metrics(run1[0], "same_model")  # same checkpoint, same seeds: same numbers


def test_mismatched_differs_in_beats_not_in_motion(run1):
    report, out = run1
    n, m = _metrics(report, "N"), _metrics(report, "M")
    mc = next(c for c in report["conditions"] if c["name"] == "M")
    assert mc["speech_of"] == ["Recording_008", "Recording_007"]
    for key in MOTION_ONLY:
        assert m[key] == n[key], key
    assert m["beat_consistency"] != n["beat_consistency"]
    assert set(MOTION_ONLY) <= set(report["n_equals_m"])
    assert "beat_consistency" not in report["n_equals_m"]
    assert "pairwise_diversity" in report["undefined_for_n_or_m"]
    md = (out / "report.md").read_text()
    assert "Cannot judge appropriateness" in md
    header = md.splitlines()[[ln.startswith("| condition") for ln in md.splitlines()].index(True)]
    assert "jerk (cm/s³) †" in header and "FGD 60 †" in header
    assert "beat cons. †" not in header and "beat cons." in header


def test_semantic_classifier_scores(run1):
    report = run1[0]
    sem = report["semantic"]
    assert sem["classes"] == 2 and sem["train_segments"] == 12 and sem["test_segments"] == 4
    assert sem["test_segments_unseen_label"] == 0
    for cond in report["conditions"]:
        assert 0.0 <= cond["metrics"]["semantic_top1"] <= 1.0
        assert cond["metrics"]["semantic_top5"] == 1.0  # only 2 labels
        # M: the speech of the longer recording 007 over the motion of 008 (3.25 s): its second
        # half ends after the motion does and is dropped
        assert cond["segments"] == (3 if cond["name"] == "M" else 4)


def test_evaluation_is_deterministic(run1, eval_corpus, tiny_model, tmp_path):
    report, out = run1
    _run(eval_corpus, tiny_model, tmp_path / "run2")  # encoders and classifier now from the cache
    assert (tmp_path / "run2" / "report.json").read_text() == (out / "report.json").read_text()
    cached = json.loads((tmp_path / "run2" / "timings.json").read_text())["from_cache"]
    assert cached and all(cached.values())
    assert sorted(p.name for p in (eval_corpus / ".cgvu_cache").glob("fgd_w*.pt")) == sorted(
        info["encoder"] for info in report["fgd"].values()
    )


def test_other_seed_other_derangement_and_samples(run1, eval_corpus, tiny_model, tmp_path):
    other = _run(eval_corpus, tiny_model, tmp_path / "seed1", seed=1, ablations={})
    assert _metrics(other, "N") == _metrics(run1[0], "N")
    assert _metrics(other, "model")["jerk"] != _metrics(run1[0], "model")["jerk"]


def test_without_manifest_and_single_recording(tiny_corpus, tiny_features, tiny_model, tmp_path):
    corpus = _copy_corpus(tiny_corpus, tmp_path / "corpus", None, None)  # 1 test recording, no manifest
    report = E.evaluate(corpus, tmp_path / "out", checkpoint=tiny_model, samples=1, quick=True, progress=False)
    assert [c["name"] for c in report["conditions"]] == ["N", "static", "model"]
    assert any("no manifest.json" in n for n in report["notes"])
    assert any("M (mismatched) needs at least 2 recordings" in n for n in report["notes"])
    assert report["semantic"] is None
    for cond in report["conditions"]:
        assert cond["metrics"]["semantic_top1"] is None and cond["metrics"]["pairwise_diversity"] is None
    md = (tmp_path / "out" / "report.md").read_text()
    assert "no manifest.json" in md and "n/a" in md


def test_derangement():
    for n in (2, 3, 7):
        p = E.derangement(n, seed=3)
        assert sorted(p) == list(range(n)) and not (p == np.arange(n)).any()
        assert (E.derangement(n, seed=3) == p).all()
    assert {tuple(E.derangement(7, s)) for s in range(10)} != {tuple(E.derangement(7, 0))}
    with pytest.raises(ValueError, match="at least 2"):
        E.derangement(1, 0)


def test_classifier_separates_and_round_trips(tmp_path):
    rng = np.random.default_rng(0)
    t = np.arange(40)[:, None, None] / 20

    def clip(kind):
        base = rng.normal(0, 1, (1, 3, 3))
        wave = np.sin(2 * np.pi * (0.5 if kind == "slow" else 2.0) * t) * 10
        return base + wave + rng.normal(0, 0.5, (40, 3, 3))

    labels = ["slow", "fast"] * 10
    train = [clip(k) for k in labels]
    clf, path, cached = classifier.gesture_classifier(train, labels, tmp_path)
    assert not cached and path.is_file() and clf.labels == ["fast", "slow"]
    test = [clip(k) for k in ("slow", "fast", "fast")]
    assert [clf.labels[r[0]] for r in clf.ranked(test)] == ["slow", "fast", "fast"]
    again, path2, cached = classifier.gesture_classifier(train, labels, tmp_path)
    assert cached and path2 == path
    np.testing.assert_array_equal(again.scores(test), clf.scores(test))


def test_bad_input(eval_corpus, tiny_model, tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        E.evaluate(eval_corpus, tmp_path / "o", checkpoint=tmp_path / "missing.pt", progress=False)
    with pytest.raises(ValueError, match="clash"):
        E.evaluate(eval_corpus, tmp_path / "o", checkpoint=tiny_model, ablations={"N": tiny_model}, progress=False)
    with pytest.raises(ValueError, match="samples"):
        E.evaluate(eval_corpus, tmp_path / "o", checkpoint=tiny_model, samples=0, progress=False)
    # checked before any work: a temperature out of range, or one given twice (both named "model T=1")
    with pytest.raises(ValueError, match=r"temperatures must be in 0.05-10.0, got \[0.0\]"):
        E.evaluate(eval_corpus, tmp_path / "o", checkpoint=tiny_model, temperatures=(0.5, 0.0), progress=False)
    with pytest.raises(ValueError, match=r"more than once: \[1.0\]"):
        E.evaluate(eval_corpus, tmp_path / "o", checkpoint=tiny_model, temperatures=(1, 1.0), progress=False)
    (tmp_path / "file").write_text("x")
    with pytest.raises(FileExistsError, match="is a file"):
        E.evaluate(eval_corpus, tmp_path / "file", checkpoint=tiny_model, progress=False)


class _HeightClassifier:
    """A stand-in gesture classifier: label 1 when a clip's mean height is above 0, else 0."""

    labels = ["low", "high"]

    def ranked(self, cuts):
        hi = np.array([c[..., 1].mean() > 0 for c in cuts])
        return np.stack([hi.astype(int), 1 - hi.astype(int)], axis=1)


def test_label_variety_counts_pairs_that_make_different_gestures():
    segs = [spec.Speech("r", np.zeros(0), 40, [(0, 20, "a"), (20, 40, "b")])]
    low, high = np.full((40, 3, 3), -1.0), np.full((40, 3, 3), 1.0)
    jitter = low + 0.01 * np.random.default_rng(0).normal(size=low.shape)
    clf = _HeightClassifier()
    assert E._label_variety([[low], [jitter]], [0], segs, clf) == 0.0  # jitter is not another gesture
    assert E._label_variety([[low], [high]], [0], segs, clf) == 1.0
    assert E._label_variety([[low], [high], [jitter]], [0], segs, clf) == pytest.approx(2 / 3)


def test_temperature_sweep_adds_one_condition_per_temperature(eval_corpus, tiny_model, tmp_path):
    report = _run(eval_corpus, tiny_model, tmp_path / "sweep", ablations={}, temperatures=(0.25, 2.0))
    conds = {c["name"]: c for c in report["conditions"]}
    assert {"model", "model T=0.25", "model T=2"} <= set(conds)
    assert "temperature 0.25" in conds["model T=0.25"]["description"]
    assert conds["model T=0.25"]["metrics"] != conds["model T=2"]["metrics"]
    assert conds["model"]["metrics"]["label_variety"] is not None
    from cgvu.checkpoint import load

    own = load(tiny_model).config.sampling_temperature
    assert [c["info"]["temperature"] for c in (conds["model"], conds["model T=0.25"])] == [own, 0.25]
    assert (tmp_path / "sweep" / "temperature.png").is_file()  # the sweep's picture


def test_sample_variety_on_the_labelled_segments(run1, eval_corpus):
    report, out = run1
    assert not (out / "temperature.png").exists()  # no sweep asked for, no sweep picture
    var = report["variety"]
    # the halves manifest: labels "first half" and "second half" on each of the 8 recordings, one take
    # per row (no "take" key): 8 takes and 28 pairs per label; the 2 test recordings have 4 segments
    assert (var["labels"], var["takes"], var["pairs"]) == (2, 16, 56)
    assert (var["segments"], var["segments_total"]) == (4, 4)
    assert var["frames"] == E.TAKE_FRAMES and "time normalisation" in var["method"]
    assert (eval_corpus / ".cgvu_cache" / var["reference"]).is_file()
    n, m, static, model = (_metrics(report, k) for k in ("N", "M", "static", "model"))
    assert n["take_distance"] == pytest.approx(var["take_distance_cm"]) and n["take_distance"] > 0
    assert m["take_distance"] is None and model["take_distance"] is None
    for key in ("segment_sample_distance", "sample_take_ratio", "best_of_s_distance", "mean_of_s_distance"):
        assert n[key] is None and m[key] is None, key
    # the static condition's samples are one pose: 0 apart, and the best sample is every sample
    assert static["segment_sample_distance"] == 0.0 and static["sample_take_ratio"] == 0.0
    assert static["best_of_s_distance"] == pytest.approx(static["mean_of_s_distance"]) and static["best_of_s_distance"] > 0
    assert model["segment_sample_distance"] > 0
    assert model["sample_take_ratio"] == pytest.approx(model["segment_sample_distance"] / n["take_distance"])
    assert model["best_of_s_distance"] < model["mean_of_s_distance"]
    assert {"segment_sample_distance", "take_distance"} <= set(report["undefined_for_n_or_m"])
    md = (out / "report.md").read_text()
    assert "## Sample variety on the labelled segments" in md and "over 56 pairs of 16 takes of 2 labels" in md
    assert "seg. takes apart is the natural reference" in md
    # every test take has 7 other takes of its label: the nearest no further than the average one
    assert var["takes_scored"] == 4 and 0 < var["nearest_other_take_cm"] < var["other_take_cm"]
    assert f"lies {var['nearest_other_take_cm']:.2f} cm away" in md


def _variety_speech():
    return [spec.Speech("r", np.zeros(0), 40, [(0, 20, "a"), (20, 40, "b")])]


def test_segment_variety_known_answers():
    rng = np.random.default_rng(1)
    nat = rng.normal(0, 10, (40, 3, 3))
    ref = E._Reference([nat], np.array([0]), np.array([1, 2]), {}, _variety_speech(), None)
    same = E._segment_variety([[nat + [3.0, 4.0, 0.0]]] * 4, [0], ref)  # 4 identical samples, 5 cm off
    assert same["segment_sample_distance"] == 0.0
    assert same["best_of_s_distance"] == pytest.approx(5.0) and same["mean_of_s_distance"] == pytest.approx(5.0)
    # samples 0, 2 and 6 cm off the natural take along y: pairs 2, 6, 4 cm apart; best 0, mean 8/3
    draws = [[nat + [0.0, dy, 0.0]] for dy in (0.0, 2.0, 6.0)]
    got = E._segment_variety(draws, [0], ref)
    assert got["segment_sample_distance"] == pytest.approx(4.0)
    assert got["best_of_s_distance"] == pytest.approx(0.0) and got["mean_of_s_distance"] == pytest.approx(8 / 3)
    one = E._segment_variety(draws[:1], [0], ref)  # one sample: nothing apart, best = mean
    assert one["segment_sample_distance"] is None and one["best_of_s_distance"] == one["mean_of_s_distance"] == 0.0


def test_natural_takes_count_each_take_once_without_held_frames(tmp_path):
    # a recording at 20 fps: take A (frames 10-29, held 3 frames before at 60 fps = 1 frame at 20 fps),
    # then take A again (a second pass) and take B; the held frames are far away so a kept one shows
    clip = np.zeros((80, 2, 3))
    clip[9] = clip[30] = 1000.0  # held frames of the first row
    clip[10:30] = 1.0
    clip[40:60] = 1.0
    clip[60:75] = 5.0
    manifest = [
        {"recording": "r", "start_s": 9 / 20, "end_s": 31 / 20, "label": "x", "take": "A-1", "pad_before": 3, "pad_after": 3},
        {"recording": "r", "start_s": 40 / 20, "end_s": 60 / 20, "label": "x", "take": "A-1"},
        {"recording": "r", "start_s": 60 / 20, "end_s": 75 / 20, "label": "x", "take": "A-2"},
        {"recording": "gone", "start_s": 0.0, "end_s": 1.0, "label": "x", "take": "A-3"},  # not in the clips
        {"recording": "r", "start_s": 0.0, "end_s": 3 / 20, "label": "y", "take": "B-1"},  # too short
    ]
    # a take warped onto another take's speech (takes_per_speech) is not a natural take: left out
    warped = {"recording": "r", "start_s": 0.0, "end_s": 2.0, "label": "x", "take": "A-2", "speech_take": "A-1"}
    takes = E.natural_takes([warped] + manifest, {"r": clip})
    assert list(takes) == ["x"] and [len(t) for t in takes["x"]] == [20, 15]
    assert takes["x"][0].max() == 1.0  # the held frames are not part of the take
    per_label, path, cached = E.take_reference(takes, tmp_path)
    assert not cached and per_label["x"] == {"cm": pytest.approx(4 * np.sqrt(3)), "takes": 2, "pairs": 1}
    again, path2, cached = E.take_reference(takes, tmp_path)
    assert cached and path2 == path and again == per_label
    assert E.take_reference({"x": takes["x"][:1]}, tmp_path)[0]["x"] == {"cm": None, "takes": 1, "pairs": 0}


def test_other_take_distances_known_answers():
    # label x: take A-1 in the scored recording "v" (once per pass: two rows), A-2 and A-3 in "t",
    # 1 and 3 cm away along x on every frame and joint; label y has one take (not scored)
    clip = lambda dx, n=20: np.zeros((n, 2, 3)) + [dx, 0.0, 0.0]  # noqa: E731
    clips = {"v": np.concatenate([clip(0.0), clip(0.0), clip(7.0)]), "t": np.concatenate([clip(1.0), clip(3.0, 30)])}
    manifest = [
        {"recording": "v", "start_s": 0.0, "end_s": 1.0, "label": "x", "take": "A-1"},
        {"recording": "v", "start_s": 1.0, "end_s": 2.0, "label": "x", "take": "A-1"},
        {"recording": "v", "start_s": 2.0, "end_s": 3.0, "label": "y", "take": "B-1"},
        {"recording": "t", "start_s": 0.0, "end_s": 1.0, "label": "x", "take": "A-2"},
        {"recording": "t", "start_s": 1.0, "end_s": 2.5, "label": "x", "take": "A-3"},  # longer: time-normalised
    ]
    got = E.other_take_distances(manifest, clips, {"v"})
    assert got == {"nearest_other_take_cm": pytest.approx(1.0), "other_take_cm": pytest.approx(2.0), "takes_scored": 1}
    both = E.other_take_distances(manifest, clips, {"v", "t"})  # 1 and 2 away; A-3: 3 and 2 away
    assert both["takes_scored"] == 3 and both["nearest_other_take_cm"] == pytest.approx((1 + 1 + 2) / 3)
    assert both["other_take_cm"] == pytest.approx((2 + 1.5 + 2.5) / 3)
    assert E.other_take_distances(manifest, clips, {"nowhere"}) is None
    # rows without a take are each their own take
    plain = [dict(m, take=None) for m in manifest[:2]]
    assert E.other_take_distances(plain, clips, {"v"}) == {"nearest_other_take_cm": 0.0, "other_take_cm": 0.0, "takes_scored": 2}


def test_n_m_agreement_sorts_metrics_into_equal_and_undefined():
    keys = spec.METRIC_KEYS
    n = dict.fromkeys(keys, 1.0)
    m = dict(n, **{keys[0]: 1.0 + 1e-12, keys[1]: 2.0, keys[2]: None})
    equal, undefined = E._n_m_agreement({"N": {"metrics": n}, "M": {"metrics": m}})
    assert equal == [k for k in keys if k not in keys[1:3]]  # within EQUAL_RTOL counts as equal
    assert undefined == [keys[2]]
    assert E._n_m_agreement({"N": {"metrics": n}}) == ([], [])  # no M: nothing to compare


def test_run_log_times_steps_in_the_order_they_end():
    run = E._RunLog()
    with run.timed("outer"):
        with run.timed("inner"):
            pass
    assert list(run.timings) == ["inner", "outer"] and all(v >= 0 for v in run.timings.values())
