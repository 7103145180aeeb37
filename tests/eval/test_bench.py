"""``python -m cgvu bench --training``: training frames per second per mode and thread count."""

import json

from cgvu.cli import build_parser
from cgvu.config import preset
from cgvu.eval.bench import BASELINE_MODE, TRAINING_MODES, run_training_bench


def test_training_bench_times_every_mode_on_each_thread_count(tiny_corpus, tiny_features, tmp_path, capsys):
    out = tmp_path / "training.json"
    rows = run_training_bench(tiny_corpus, out=out, threads=(1, 2), steps=1, rounds=1)
    assert [(r["mode"], r["threads"]) for r in rows] == [(m[0], k) for m in TRAINING_MODES for k in (1, 2)]
    assert all(r["frames_per_s"] > 0 and r["step_ms"] > 0 for r in rows)
    passes = {m[0]: preset(m[1]).with_overrides(list(m[2])).train.sched_sampling_passes for m in TRAINING_MODES}
    assert passes[BASELINE_MODE] == 0 and sorted(passes.values())[-2:] == [1, 2]  # what each row says it runs
    assert preset("default").train.sched_sampling_passes == passes["scheduled sampling, 2 parallel passes (default)"]
    base = next(r for r in rows if r["mode"] == BASELINE_MODE and r["threads"] == 1)
    assert base["ratio"] == 1.0
    assert json.loads(out.read_text())["rows"] == rows
    printed = capsys.readouterr().out
    assert all(m[0] in printed for m in TRAINING_MODES)
    a = build_parser().parse_args(["bench", "--training", str(tiny_corpus), "--cache-dir", str(tmp_path)])
    assert a.training == tiny_corpus and a.cache_dir == tmp_path
