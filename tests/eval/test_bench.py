"""``python -m cgvu bench``: every stage's real-time factor per case; ``--training``: training
frames per second per mode and thread count."""

import json

import pytest

from cgvu.cli import build_parser
from cgvu.config import preset
from cgvu.eval.bench import BASELINE_MODE, CASES, SPEED_COLUMNS, TRAINING_MODES, run_bench, run_training_bench, speed_table


def test_the_default_cases_hold_the_apps_typical_request():
    assert (20.0, 3) in CASES and {(10.0, 1), (10.0, 4), (60.0, 1), (60.0, 4)} <= set(CASES)


@pytest.mark.slow
def test_bench_times_every_stage_of_every_case(tiny_model, tmp_path, capsys):
    out = tmp_path / "bench.json"
    rows = run_bench(tiny_model, render=True, out=out, cases=((2.0, 1), (3.0, 2)))
    assert [(r["speech_s"], r["samples"]) for r in rows] == [(2.0, 1), (3.0, 2)]
    for r in rows:
        stages = ("features", "alignment", "generation", "generation_no_check", "export", "resample_60fps", "render")
        for stage in (*stages, "recognition"):
            t, rtf = r[f"{stage}_s"], r[f"{stage}_rtf"]  # seconds rounded to 1 ms (a fast stage: 0), the ratio to 0.1
            assert t >= 0 and r["speech_s"] / (t + 5e-4) - 0.05 <= rtf <= r["speech_s"] / max(t - 5e-4, 1e-6) + 0.05, stage
    assert json.loads(out.read_text())["rows"] == rows
    printed = capsys.readouterr().out
    assert "2 s speech, 1 sample(s)" in printed and "3 s speech, 2 sample(s)" in printed
    assert speed_table(rows) in printed  # the README's table is what the run prints


def test_the_speed_table_has_a_row_per_case_and_each_stages_ratio():
    rows = [
        {
            "speech_s": 20.0,
            "samples": 3,
            "features_rtf": 204.0,
            "alignment_rtf": 50.0,
            "text_check_rtf": 14.0,
            "text_check_wait_s": 1.19,
            "generation_rtf": 104.0,
            "generation_no_check_rtf": 120.5,
            "export_rtf": 406.0,
            "resample_60fps_rtf": 190.0,
            "render_rtf": 2.8,
            "recognition_rtf": 20.0,
            "total_without_render_rtf": 10.0,
        },
        {"speech_s": 60.0, "samples": 1, "features_rtf": 264.0, "generation_rtf": 120.0},  # bench --no-render and less
    ]
    lines = speed_table(rows).splitlines()
    assert len(lines) == 4 and lines[0].count("|") == len(SPEED_COLUMNS) + 3
    cells = [c.strip() for c in lines[2].strip("|").split("|")]
    assert cells[:2] == ["20 s", "3"] and cells[2 + [c for c, _ in SPEED_COLUMNS].index("render")] == "2.8x"
    assert cells[4] == "14x (waited 1.19 s)" and cells[6] == "120.5x"
    last = [c.strip() for c in lines[3].strip("|").split("|")]
    assert last[:3] == ["60 s", "1", "264x"] and last.count("-") == len(SPEED_COLUMNS) - 2


@pytest.mark.parametrize("native_bf16", [True, False])
def test_training_bench_times_every_mode_on_each_thread_count(
    tiny_corpus, tiny_features, tmp_path, capsys, monkeypatch, native_bf16
):
    monkeypatch.setattr("cgvu.train.native_bf16", lambda: native_bf16)  # with a bfloat16 unit or without
    out = tmp_path / "training.json"
    rows = run_training_bench(tiny_corpus, out=out, threads=(1, 2), steps=1, rounds=1)
    assert [(r["mode"], r["threads"]) for r in rows] == [(m[0], k) for m in TRAINING_MODES for k in (1, 2)]
    bf16 = {m[0] for m in TRAINING_MODES if "train.bf16=true" in m[2]}
    assert len(bf16) == 2
    for r in rows:
        if r["mode"] in bf16 and not native_bf16:  # emulated bfloat16 is not timed: the row says why
            assert "no bfloat16 matrix unit" in r["skipped"] and "frames_per_s" not in r
        else:
            assert r["frames_per_s"] > 0 and r["step_ms"] > 0 and "skipped" not in r
    cfgs = {m[0]: preset(m[1]).with_overrides(list(m[2])).train for m in TRAINING_MODES}
    passes = {k: c.sched_sampling_passes for k, c in cfgs.items()}
    assert passes[BASELINE_MODE] == 0 and not cfgs[BASELINE_MODE].fused_optimizer  # what each row says it runs
    assert passes["scheduled sampling, 1 parallel pass"] == 1 and passes["2 parallel passes, fused AdamW"] == 2
    assert cfgs["2 parallel passes, fused AdamW"].fused_optimizer
    assert cfgs["scheduled sampling, 2 parallel passes (autoregressive)"] == preset("autoregressive").train
    assert cfgs["speech-driven, no past poses (default)"] == preset("default").train
    base = next(r for r in rows if r["mode"] == BASELINE_MODE and r["threads"] == 1)
    assert base["ratio"] == 1.0
    assert json.loads(out.read_text())["rows"] == rows
    printed = capsys.readouterr().out
    assert all(m[0] in printed for m in TRAINING_MODES)
    a = build_parser().parse_args(["bench", "--training", str(tiny_corpus), "--cache-dir", str(tmp_path)])
    assert a.training == tiny_corpus and a.cache_dir == tmp_path
