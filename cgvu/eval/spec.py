"""What the evaluation measures and compares: the metrics (key, header, format, which way is better)
and the conditions (natural N, mismatched M, static, models), each a set of motion clips paired with speech."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

BUILTIN = ("N", "M", "static")


@dataclass(frozen=True)
class MetricSpec:
    """One metric column of the report: its key, header, number format and which way is better."""

    key: str
    header: str
    fmt: str
    better: str


METRICS: tuple[MetricSpec, ...] = (
    MetricSpec("jerk", "jerk (cm/s³)", "{:.0f}", "close to N"),
    MetricSpec("jerk_ratio", "jerk / N", "{:.3f}", "close to 1"),
    MetricSpec("acceleration", "accel. (cm/s²)", "{:.1f}", "close to N"),
    MetricSpec("acceleration_ratio", "accel. / N", "{:.3f}", "close to 1"),
    MetricSpec("hellinger_wrists", "H wrists", "{:.3f}", "lower"),
    MetricSpec("hellinger_upper_body", "H upper body", "{:.3f}", "lower"),
    MetricSpec("fgd_w30", "FGD 30", "{:.2f}", "lower"),
    MetricSpec("fgd_w60", "FGD 60", "{:.2f}", "lower"),
    MetricSpec("beat_consistency", "beat cons.", "{:.3f}", "close to N"),
    MetricSpec("motion_beat_rate", "motion beats/s", "{:.2f}", "close to N"),
    MetricSpec("pairwise_diversity", "div. pairs (cm)", "{:.2f}", "higher (0 = deterministic)"),
    MetricSpec("label_variety", "label var.", "{:.3f}", "higher (0 = one gesture)"),
    # sample variety on the labelled segments, against two natural takes of the same label
    MetricSpec("segment_sample_distance", "seg. samples apart (cm)", "{:.2f}", "close to N's takes apart (0 = one gesture)"),
    MetricSpec("take_distance", "seg. takes apart (cm)", "{:.2f}", "N's row only: two natural takes of the segment's label"),
    MetricSpec("sample_take_ratio", "apart / takes", "{:.3f}", "close to 1 (0 = one gesture)"),
    MetricSpec("best_of_s_distance", "best-of-S to N (cm)", "{:.2f}", "lower"),
    MetricSpec("mean_of_s_distance", "mean-of-S to N (cm)", "{:.2f}", "lower (grows with variety)"),
    MetricSpec("l1_diversity", "L1 div. (cm)", "{:.2f}", "close to N"),
    MetricSpec("semantic_top1", "sem. top-1", "{:.3f}", "higher (N = ceiling)"),
    MetricSpec("semantic_top5", "sem. top-5", "{:.3f}", "higher (N = ceiling)"),
)
METRIC_KEYS = tuple(m.key for m in METRICS)
# metrics that look at the motion alone, never at the speech it is paired with: N == M by construction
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
    "pairwise_diversity",
    "label_variety",
    "l1_diversity",
)


@dataclass
class Speech:
    """One recording's speech side: audio onsets (s), its length in frames, its labelled segments."""

    stem: str
    onsets_s: np.ndarray  # (K,)
    n_frames: int  # 20 fps frames of the audio
    segments: list[tuple[int, int, str]] = field(default_factory=list)  # (first frame, end frame, label)


@dataclass
class Condition:
    """One evaluated condition (natural, mismatched, static or a model) and its sampled clips, positions in cm."""

    name: str
    kind: str  # natural | mismatched | static | model
    description: str
    draws: list[list[np.ndarray]]  # draws[d][i]: clip i (T_i, K, 3), hip-centric upper body, cm
    speech: list[int]  # clip i is paired with the speech of recording speech[i]
    checkpoint: str | None = None
    info: dict = field(default_factory=dict)
