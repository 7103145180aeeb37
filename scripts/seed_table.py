"""Recipes over training seeds: the per-seed table and mean ± sd of `evaluate` reports.

    python scripts/seed_table.py base=EV_S0,EV_S1,EV_S2 v8=EV_V0,EV_V1,EV_V2 [--against base]

Each EV is an `evaluate` output folder (its report.json) of one training seed; the main model's
condition ("model", at its own temperature) is read. Prints a Markdown table: one row per seed, then
each recipe's mean ± sd, then with ``--against`` the difference of each recipe's mean from that one's
and the smallest difference the seeds resolve, 2 sd sqrt(2 / n) (two standard errors of a
difference of two n-seed means, sd the reference recipe's). With ``--paired`` (the recipes' seeds
pair up in the order given, e.g. a candidate resumed from each reference seed's checkpoint) also the
per-seed differences' mean ± sd and what they resolve, 2 sd_d / sqrt(n).
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from pathlib import Path

COLUMNS = [  # (report key, header, format); acceleration is read against N's
    ("segment_sample_distance", "samples apart (cm)", "{:.2f}"),
    ("sample_take_ratio", "apart / takes", "{:.3f}"),
    ("best_of_s_distance", "best-of-S (cm)", "{:.2f}"),
    ("mean_of_s_distance", "mean-of-S (cm)", "{:.2f}"),
    ("label_variety", "label var.", "{:.3f}"),
    ("fgd_w30", "FGD 30", "{:.2f}"),
    ("jerk_ratio", "jerk / N", "{:.2f}"),
    ("acceleration_ratio", "accel. / N", "{:.2f}"),
    ("semantic_top1", "top-1", "{:.3f}"),
    ("semantic_top5", "top-5", "{:.3f}"),
]


def model_metrics(report: dict, condition: str = "model") -> dict:
    """The condition's metrics of a report dict, with ``acceleration_ratio`` (its acceleration over N's)."""
    by_name = {c["name"]: c["metrics"] for c in report["conditions"]}
    if condition not in by_name:
        raise SystemExit(f"the report has no condition {condition!r}; it has {sorted(by_name)}")
    m = dict(by_name[condition])
    n_acc = (by_name.get("N") or {}).get("acceleration")
    m["acceleration_ratio"] = m["acceleration"] / n_acc if n_acc and m.get("acceleration") is not None else None
    return m


def summarise(runs: dict[str, list[dict]]) -> dict[str, dict[str, tuple[float, float | None]]]:
    """recipe -> key -> (mean, sd over its seeds; None for one seed: a seed's sd is not known from itself)."""
    out = {}
    for recipe, rows in runs.items():
        out[recipe] = {}
        for key, _, _ in COLUMNS:
            vals = [r[key] for r in rows if r.get(key) is not None]
            if vals:
                out[recipe][key] = (statistics.mean(vals), statistics.stdev(vals) if len(vals) > 1 else None)
    return out


def table(runs: dict[str, list[dict]], labels: dict[str, list[str]], against: str | None = None, paired: bool = False) -> str:
    """The Markdown table (see the module's docstring)."""
    head = "| run | " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 1)]
    cell = lambda v, f: "" if v is None else f.format(v)  # noqa: E731
    for recipe, rows in runs.items():
        for name, r in zip(labels[recipe], rows):
            lines.append(f"| {recipe} {name} | " + " | ".join(cell(r.get(k), f) for k, _, f in COLUMNS) + " |")
    stats = summarise(runs)
    for recipe, s in stats.items():
        n = len(runs[recipe])
        if n < 2:  # the seed's own row says it all
            continue
        row = [f"{f.format(s[k][0])} ± {f.format(s[k][1])}" if k in s else "" for k, _, f in COLUMNS]
        lines.append(f"| **{recipe}**, mean ± sd of {n} | " + " | ".join(row) + " |")
    if against is not None:
        if against not in stats:
            raise SystemExit(f"--against {against!r} is none of the recipes {sorted(stats)}")
        ref, n_ref = stats[against], len(runs[against])
        for recipe, s in stats.items():
            if recipe != against:
                row = [f"{s[k][0] - ref[k][0]:+.3g}" if k in s and k in ref else "" for k, _, _ in COLUMNS]
                lines.append(f"| {recipe} - {against} | " + " | ".join(row) + " |")
        if n_ref > 1:  # one seed of the reference: no sd, nothing to say what a difference resolves
            row = [f"{2 * ref[k][1] * math.sqrt(2 / n_ref):.3g}" if k in ref else "" for k, _, _ in COLUMNS]
            lines.append(f"| resolved difference (2 sd sqrt(2/{n_ref})) | " + " | ".join(row) + " |")
        if paired:
            lines += [_paired_row(runs[r], runs[against], f"{r} - {against}, paired") for r in stats if r != against]
    return "\n".join(lines)


def _paired_row(rows: list[dict], ref: list[dict], title: str) -> str:
    """Per-seed differences (seeds paired in order): mean ± sd, and 2 sd / sqrt(n)."""
    if len(rows) != len(ref):
        raise SystemExit(f"--paired needs as many seeds on both sides, got {len(rows)} and {len(ref)}")
    cells = []
    for key, _, _ in COLUMNS:
        d = [a[key] - b[key] for a, b in zip(rows, ref) if a.get(key) is not None and b.get(key) is not None]
        if not d:
            cells.append("")
            continue
        if len(d) < 2:
            cells.append(f"{d[0]:+.3g} (one pair)")
            continue
        sd = statistics.stdev(d)
        cells.append(f"{statistics.mean(d):+.3g} ± {sd:.2g} (res. {2 * sd / math.sqrt(len(d)):.2g})")
    return f"| {title} | " + " | ".join(cells) + " |"


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("recipes", nargs="+", metavar="NAME=EV[,EV...]")
    ap.add_argument("--against", default=None, help="the reference recipe of the differences")
    ap.add_argument("--condition", default="model", help="the report's condition to read (default: model)")
    ap.add_argument("--paired", action="store_true", help="with --against: the seeds pair up in the order given")
    a = ap.parse_args(argv)
    runs, labels = {}, {}
    for spec in a.recipes:
        name, _, folders = spec.partition("=")
        if not folders:
            raise SystemExit(f"give NAME=EV[,EV...], got {spec!r}")
        paths = [Path(f) for f in folders.split(",")]
        runs[name] = [model_metrics(json.loads((p / "report.json").read_text()), a.condition) for p in paths]
        labels[name] = [p.name for p in paths]
    print(table(runs, labels, a.against, a.paired))


if __name__ == "__main__":
    main()
