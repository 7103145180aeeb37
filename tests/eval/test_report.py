"""cgvu.eval.report: report.md's sections rendered on their own from small report dicts."""

from __future__ import annotations

from cgvu.eval import report as R


def _report(conditions=("N", "M"), eq=(), undefined=()) -> dict:
    metrics = [
        {"key": "jerk", "header": "jerk"},
        {"key": "beat_consistency", "header": "BEAT"},
        {"key": "take_distance", "header": "takes"},
    ]
    return {
        "metrics": metrics,
        "conditions": [{"name": n} for n in conditions],
        "n_equals_m": list(eq),
        "undefined_for_n_or_m": list(undefined),
    }


def test_n_vs_m_section_without_m():
    lines = R._md_n_vs_m(_report(conditions=("N", "static")))
    assert lines[-1].startswith("No M condition") and len(lines) == 4


def test_n_vs_m_section_splits_motion_only_from_speech_metrics():
    text = "\n".join(R._md_n_vs_m(_report(eq=("jerk", "beat_consistency"), undefined=("take_distance",))))
    assert "N and M are equal for jerk, BEAT." in text
    assert "jerk: equal by construction" in text
    assert "BEAT: these see the speech, yet N and M score the same" in text
    assert "N and M differ for" not in text  # every metric is equal or undefined
    assert "Not defined for N or M: takes (one natural take per speech; seg. takes apart is the natural" in text


def test_n_vs_m_section_names_the_metrics_that_differ():
    lines = R._md_n_vs_m(_report(eq=("jerk",)))
    assert "N and M differ for BEAT, takes: only these see the pairing with the speech." in lines
    assert not any("these see the speech, yet" in line for line in lines)


def test_fgd_section_says_which_encoders_came_from_the_cache():
    rep = {"split": "test", "fgd": {"30": {"encoder": "a.pt", "epochs": 2, "train_windows": 5, "test_windows": 1}}}
    assert (
        R._md_fgd(rep, {"a.pt": True})[-1] == "- window 30: a.pt (from the cache, 2 epochs, 5 training windows, 1 test windows)"
    )
    assert R._md_fgd(rep, None)[-1] == "- window 30: a.pt (2 epochs, 5 training windows, 1 test windows)"
    assert R._md_fgd({"fgd": {}}, None) == []
