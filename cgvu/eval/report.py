"""The evaluation report: report.md (tables of every condition and metric) and its pictures (speed
histograms, metrics per condition)."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from cgvu.eval import metrics
from cgvu.eval.spec import BUILTIN, METRICS, MOTION_ONLY, Condition
from cgvu.outputs import plots


def _fmt(v, fmt: str) -> str:
    return "n/a" if v is None else fmt.format(v)


def render_markdown(report: dict, timings: dict | None = None, from_cache: dict | None = None) -> str:
    """report.md from a report.json dict (plus run times and which helpers came from the cache):
    the summary and metric table, then one section each (see the ``_md_*`` helpers)."""
    lines = _md_summary(report) + _md_table(report) + _md_conditions(report) + _md_n_vs_m(report)
    lines += _md_variety(report) + _md_semantic(report) + _md_fgd(report, from_cache) + _md_footer(report, timings)
    return "\n".join(lines) + "\n"


def _md_summary(report: dict) -> list[str]:
    """The title and one paragraph of counts (recordings, frames, onsets, segments, FGD windows)."""
    c = report["counts"]
    return [
        f"# Objective evaluation: {report['corpus']}, split {report['split']}",
        "",
        f"{c['recordings']} recordings, {c['frames']} frames ({c['duration_s']:.1f} s) at {report['fps']} fps; "
        f"{c['onsets']} audio onsets; {c['segments']} labelled segments; "
        + ", ".join(f"{n} FGD windows of {w} frames" for w, n in c["fgd_windows"].items())
        + f"; {c['upper_body_joints']} upper-body joints (hip-centric). Model conditions: "
        f"{report['samples']} sample(s) per recording, seed {report['seed']}"
        + (" (quick mode)" if report["quick"] else "")
        + ".",
        "",
    ]


def _md_table(report: dict) -> list[str]:
    """The table of every condition and metric (a † on the metrics where N equals M) and which way is better."""
    eq = set(report["n_equals_m"])
    head = ["condition", "draws"] + [m["header"] + (" †" if m["key"] in eq else "") for m in report["metrics"]]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    fmts = {m.key: m.fmt for m in METRICS}
    for cond in report["conditions"]:
        cells = [cond["name"], str(cond["draws"])] + [_fmt(cond["metrics"][m["key"]], fmts[m["key"]]) for m in report["metrics"]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Better: " + "; ".join(f"{m['header']}: {m['better']}" for m in report["metrics"]) + ".", ""]
    return lines


def _md_conditions(report: dict) -> list[str]:
    """## Conditions: one bullet per condition (description, checkpoint, onsets and segments)."""
    lines = ["## Conditions", ""]
    for cond in report["conditions"]:
        extra = f" ({cond['checkpoint']}; {cond['info']})" if cond["checkpoint"] else ""
        lines.append(
            f"- **{cond['name']}**: {cond['description']}{extra}; {cond['onsets']} onsets and "
            f"{cond['segments']} segments inside its clips."
        )
    return lines


def _md_n_vs_m(report: dict) -> list[str]:
    """## What can judge appropriateness: the metrics where N equals M, those that differ, those undefined."""
    lines = ["", "## What can judge appropriateness (N vs M)", ""]
    if "M" not in {cond["name"] for cond in report["conditions"]}:
        return lines + ["No M condition (fewer than 2 recordings): appropriateness cannot be checked."]
    eq = set(report["n_equals_m"])
    header = {m["key"]: m["header"] for m in report["metrics"]}
    if eq:
        lines += _md_n_equals_m(report, header)
    diff = [header[k] for k in header if k not in eq and k not in report["undefined_for_n_or_m"]]
    if diff:
        lines.append("")
        lines.append("N and M differ for " + ", ".join(diff) + ": only these see the pairing with the speech.")
    if report["undefined_for_n_or_m"]:
        lines.append("")
        lines.append(
            "Not defined for N or M: "
            + ", ".join(header[k] for k in report["undefined_for_n_or_m"])
            + " (one natural take per speech"
            + (
                "; seg. takes apart is the natural reference, N's row only"
                if "take_distance" in report["undefined_for_n_or_m"]
                else ""
            )
            + ")."
        )
    return lines


def _md_n_equals_m(report: dict, header: dict[str, str]) -> list[str]:
    """The † paragraph: the metrics N and M score equally, split into motion-only ones (equal by
    construction) and speech-seeing ones (equal in this run)."""
    motion_only = [header[k] for k in report["n_equals_m"] if k in MOTION_ONLY]
    other = [header[k] for k in report["n_equals_m"] if k not in MOTION_ONLY]
    lines = [
        "† **Cannot judge appropriateness**: N and M are equal for "
        + ", ".join(header[k] for k in report["n_equals_m"])
        + ". A metric that cannot tell matched from mismatched natural motion measures nothing "
        "about appropriateness."
    ]
    if motion_only:
        lines += [
            "",
            f"{', '.join(motion_only)}: equal by construction; they see the motion only, never the "
            "speech it is paired with (M is N's motion paired with other speech): motion quality, "
            "not appropriateness.",
        ]
    if other:
        lines += [
            "",
            f"{', '.join(other)}: these see the speech, yet N and M score the same in this run "
            "(saturated, or too few recordings / segments to tell).",
        ]
    return lines


def _md_variety(report: dict) -> list[str]:
    """## Sample variety: what the variety columns measure and the natural reference's size; [] without it."""
    var = report.get("variety")
    if not var:
        return []
    ref = _fmt(var["take_distance_cm"], "{:.2f} cm")
    return [
        "",
        "## Sample variety on the labelled segments",
        "",
        f"seg. samples apart: the mean distance between two samples for the same speech on a labelled "
        f"segment (mean per-frame, per-joint distance of the hip-centric upper body, over every sample pair, "
        f"then over the segments). seg. takes apart (N's row, {ref}): the natural reference, two natural "
        f"takes of the segment's label, over {var['pairs']} pairs of {var['takes']} takes of {var['labels']} "
        f"labels ({var['segments']} of {var['segments_total']} {report['split']} segments); method: "
        f"{var['method']}. apart / takes: their ratio (1: samples differ as much as two performances of "
        "the gesture; 0: every sample is one gesture). best-of-S / mean-of-S to N: the smallest and the "
        "mean distance from the samples to the held-out natural take on the same frames (same speech, "
        "no time normalisation)." + _md_other_takes(var),
    ]


def _md_other_takes(var: dict) -> str:
    """The sentence on the label's other natural takes, what best-of-S and mean-of-S compare with."""
    if var.get("nearest_other_take_cm") is None:
        return ""
    return (
        f" Their natural reference: from each of {var['takes_scored']} {'takes' if var['takes_scored'] != 1 else 'take'} "
        f"of the split, the nearest other natural take of its label lies {var['nearest_other_take_cm']:.2f} cm away "
        f"and the average one {var['other_take_cm']:.2f} cm (time-normalised as above): what a sampler drawing "
        "the label's other real performances would score."
    )


def _md_semantic(report: dict) -> list[str]:
    """## Semantic classifier: its classes, training and scored segments, chance levels; [] without it."""
    sem = report.get("semantic")
    if not sem:
        return []
    return [
        "",
        "## Semantic classifier",
        "",
        f"Logistic regression over {sem['classes']} gesture labels, trained on {sem['train_segments']} "
        f"natural training segments; scored on {sem['test_segments']} {report['split']} segments "
        f"({sem['test_segments_unseen_label']} with a label absent from training). Chance: top-1 "
        f"{sem['chance_top1']:.3f}, top-5 {sem['chance_top5']:.3f}. N's accuracy is the ceiling: "
        "the classifier's accuracy on real motion of that gesture.",
    ]


def _md_fgd(report: dict, from_cache: dict | None) -> list[str]:
    """## FGD encoders: one bullet per window (file, cached or trained now, epochs, windows); [] without FGD."""
    if not report["fgd"]:
        return []
    lines = ["", "## FGD encoders", ""]
    for w, info in report["fgd"].items():
        how = {True: "from the cache", False: "trained now"}.get((from_cache or {}).get(info["encoder"]), "")
        lines.append(
            f"- window {w}: {info['encoder']} ({how + ', ' if how else ''}"
            f"{info['epochs']} epochs, {info['train_windows']} training windows, "
            f"{info['test_windows']} {report['split']} windows)"
        )
    return lines


def _md_footer(report: dict, timings: dict | None) -> list[str]:
    """The notes, the list of plots and the run times (seconds per step, when given)."""
    lines = []
    if report["notes"]:
        lines += ["", "## Notes", ""] + [f"- {n}" for n in report["notes"]]
    lines += ["", "Plots: speed_histograms.png (speed distributions per condition), metrics.png."]
    if timings:
        lines += ["", "Run time: " + ", ".join(f"{k} {v:.1f} s" for k, v in timings.items()) + "."]
    return lines


_MODEL_COLORS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9")  # tab10 without its grey (C7)


def _color(names: list[str], name: str) -> str:
    """N black, M and static grey, the models the tab10 colours in their order."""
    if name == "N":
        return "black"
    if name in ("M", "static"):
        return "grey"
    models = [n for n in names if n not in BUILTIN]
    return _MODEL_COLORS[models.index(name) % len(_MODEL_COLORS)]


def _pooled_histogram(clips: Sequence[np.ndarray], joints: np.ndarray) -> np.ndarray:
    edges = metrics.SPEED_BIN_EDGES_CM_S
    sp = np.concatenate([metrics.joint_speeds(c)[:, joints].ravel() for c in clips])
    counts, _ = np.histogram(np.clip(sp, edges[0], edges[-1] - 1e-9), bins=edges)
    return counts / counts.sum()


def plot_speed_histograms(conditions: list[Condition], ub_names, wrists, speed_joints, path: Path) -> Path:
    """Joint speed histograms (cm/s, log scale) of the wrists and the upper body, one line per condition, as a PNG."""
    from matplotlib.figure import Figure

    edges = metrics.SPEED_BIN_EDGES_CM_S
    centres = (edges[:-1] + edges[1:]) / 2
    fig = Figure(figsize=(11, 4.2))
    for ax, joint_set, title in (
        (fig.add_subplot(1, 2, 1), wrists, "wrists"),
        (fig.add_subplot(1, 2, 2), speed_joints, "upper body (no Hips)"),
    ):
        names = [c.name for c in conditions]
        for cond in conditions:
            if cond.name == "M":
                continue  # M's motion is N's: the same histogram
            h = _pooled_histogram([c for d in cond.draws for c in d], joint_set)
            style = "-" if cond.kind != "static" else ":"
            ax.step(
                centres,
                np.maximum(h, 1e-5),
                where="mid",
                linestyle=style,
                lw=2.2 if cond.name == "N" else 1.3,
                color=_color(names, cond.name),
                label=cond.name,
            )
        ax.set_yscale("log")
        ax.set_ylim(1e-5, 1.0)
        ax.set_xlabel("speed (cm/s); the last bin holds all faster frames")
        ax.set_ylabel("fraction of frames")
        ax.set_title(f"joint speed, {title}")
        ax.legend(fontsize=8)
    fig.suptitle("speed histograms per condition (M = N's motion, not drawn)")
    fig.tight_layout()
    return plots.save_png(fig, path)


def plot_metrics(report: dict, path: Path) -> Path:
    """Bar charts of the headline metrics per condition from a report dict, as a PNG at ``path``."""
    from matplotlib.figure import Figure

    keys = [
        k
        for k in ("jerk_ratio", "hellinger_wrists", "fgd_w60", "beat_consistency", "l1_diversity", "semantic_top1")
        if any(c["metrics"].get(k) is not None for c in report["conditions"])
    ]
    header = {m["key"]: m["header"] for m in report["metrics"]}
    names = [c["name"] for c in report["conditions"]]
    fig = Figure(figsize=(3.2 * max(1, len(keys)), 3.6))
    for i, key in enumerate(keys):
        ax = fig.add_subplot(1, len(keys), i + 1)
        vals = [c["metrics"].get(key) for c in report["conditions"]]
        ax.bar(range(len(names)), [np.nan if v is None else v for v in vals], color=[_color(names, n) for n in names])
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=8)
        ax.set_title(header[key], fontsize=10)
    fig.tight_layout()
    return plots.save_png(fig, path)


def temperature_sweep(report: dict, default_temperature: float | None = None) -> list[tuple[float, dict]]:
    """The main model's conditions of a report ("model" and each "model T=..."), as (sampling
    temperature, metrics) sorted by temperature. "model" runs at its model's own temperature, which
    reports record since cgvu 0.3; for an older report give it as ``default_temperature`` (else
    that condition is left out)."""
    out = {}
    for c in report["conditions"]:
        if c["name"] == "model" or c["name"].startswith("model T="):
            t = (c.get("info") or {}).get("temperature")
            if t is None:
                t = default_temperature if c["name"] == "model" else float(c["name"].removeprefix("model T="))
            if t is not None:
                out.setdefault(float(t), c["metrics"])
    return sorted(out.items())


def plot_temperature_sweep(report: dict, path: Path, default_temperature: float | None = None) -> Path:
    """The temperature as the knob: samples apart / takes apart (left) and FGD30 (right) against the
    sampling temperature, from a report with a sweep (``evaluate --temperatures ... --samples S``,
    S >= 2); the natural spread (ratio 1) drawn, the model's own temperature marked."""
    from matplotlib.figure import Figure
    from matplotlib.ticker import NullLocator

    own = default_temperature
    if own is None:
        own = next((c.get("info", {}).get("temperature") for c in report["conditions"] if c["name"] == "model"), None)
    sweep = [(t, m) for t, m in temperature_sweep(report, own) if m.get("sample_take_ratio") is not None]
    if len(sweep) < 2:
        raise ValueError("the report needs the model at two or more temperatures with 2 or more samples each")
    t = np.array([p[0] for p in sweep])
    ratio = np.array([p[1]["sample_take_ratio"] for p in sweep])
    fgd = np.array([np.nan if p[1].get("fgd_w30") is None else p[1]["fgd_w30"] for p in sweep])
    fig = Figure(figsize=(6.4, 4.0), layout="constrained")
    ax = fig.subplots()
    ax.plot(t, ratio, "o-", color="tab:blue", label="samples apart / natural takes apart")
    ax.axhline(1.0, color="tab:blue", lw=0.8, ls=":", label="two natural takes of one gesture")
    ax.set(xscale="log", xlabel="sampling temperature", ylabel="samples apart / takes apart")
    ax.set_ylim(0, max(1.2, float(np.nanmax(ratio)) * 1.15))
    ax.yaxis.label.set_color("tab:blue")
    right = ax.twinx()
    right.plot(t, fgd, "s--", color="tab:red", label="FGD 30 (lower: more natural)")
    right.set_ylabel("FGD 30", color="tab:red")
    right.set_ylim(0, max(1.0, float(np.nanmax(fgd)) * 1.15))
    if own is not None:
        ax.axvline(own, color="0.4", lw=0.8, ls="--")
        ax.annotate(f"default T = {own:g}", (own, ax.get_ylim()[1] * 0.95), fontsize=8, ha="left", color="0.3")
    ax.set_xticks(t, [f"{v:g}" for v in t])
    ax.xaxis.set_minor_locator(NullLocator())
    lines = ax.get_legend_handles_labels(), right.get_legend_handles_labels()
    fig.legend(lines[0][0] + lines[1][0], lines[0][1] + lines[1][1], fontsize=8, loc="outside lower center", ncols=2)
    ax.grid(True, alpha=0.3)
    ax.set_title(f"{report.get('split', '')} split, {report.get('samples')} samples, seed {report.get('seed')}", fontsize=10)
    return plots.save_png(fig, path)
