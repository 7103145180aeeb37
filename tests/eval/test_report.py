"""cgvu.eval.report: report.md's sections rendered on their own from small report dicts."""

from __future__ import annotations

import pytest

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


def _sweep_report(with_temperature: bool = True) -> dict:
    def cond(name, t, ratio, fgd):
        info = {"temperature": t} if with_temperature else {}
        return {"name": name, "info": info, "metrics": {"sample_take_ratio": ratio, "fgd_w30": fgd}}

    return {
        "split": "val",
        "samples": 8,
        "seed": 0,
        "conditions": [
            {"name": "N", "metrics": {"sample_take_ratio": None, "fgd_w30": 0.0}},
            cond("model", 1.25, 0.7, 8.0),
            cond("paper", 0.5, 2.4, 300.0),
            cond("model T=0.25", 0.25, 0.1, 7.5),
            cond("model T=2", 2.0, 1.1, 9.0),
        ],
    }


def test_the_temperature_sweep_is_the_main_model_at_each_temperature_in_order():
    sweep = R.temperature_sweep(_sweep_report())
    assert [t for t, _ in sweep] == [0.25, 1.25, 2.0]  # the paper model is another model
    assert [m["sample_take_ratio"] for _, m in sweep] == [0.1, 0.7, 1.1]
    old = _sweep_report(with_temperature=False)  # a report written before conditions named their temperature
    assert [t for t, _ in R.temperature_sweep(old)] == [0.25, 2.0]
    assert [t for t, _ in R.temperature_sweep(old, default_temperature=1.25)] == [0.25, 1.25, 2.0]


def test_the_temperature_picture_is_drawn_and_needs_a_sweep(tmp_path):
    from PIL import Image

    path = R.plot_temperature_sweep(_sweep_report(), tmp_path / "temperature.png")
    assert Image.open(path).size[0] > 300
    one = _sweep_report()
    one["conditions"] = one["conditions"][:2]
    with pytest.raises(ValueError, match="two or more temperatures"):
        R.plot_temperature_sweep(one, tmp_path / "one.png")
