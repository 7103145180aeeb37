"""How far the samples are apart against how often each is the sentence's gesture, over many models.

    python scripts/frontier_plot.py OUT.png "variety loss=EV1,EV2" "one state=EV3" [--bars 0.6 0.40 0.65]

Each EV is an `evaluate` output folder (its report.json, 8 samples or any S >= 2); every model
condition in it (``model`` and ``model T=...``) is a point: x its ratio of samples apart to two natural
takes apart (``sample_take_ratio``), y its semantic top-1 (left panel) and top-5 (right panel). The
bars are dashed: a ratio of at least ``RATIO`` and top-1 / top-5 of at least ``TOP1`` / ``TOP5``; the
points inside them are listed. The natural take is drawn at a ratio of 1 (two natural takes are as far
apart as two natural takes) with N's top-1 / top-5, the classifier's score of a held-out performance.
The reports must share a corpus and a split (their points are comparable then). Prints the points as a
Markdown table.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

DEFAULT_BARS = (0.6, 0.40, 0.65)  # ratio, top-1, top-5 (issue 35's Deliver 2, validation rule)


def report_points(report: dict, group: str, run: str) -> list[dict]:
    """The report's model conditions as points: group, run, condition, ratio, top1, top5, fgd30."""
    points = []
    for c in report["conditions"]:
        if c["name"] != "model" and not c["name"].startswith("model T="):
            continue
        m = c["metrics"]
        if m.get("sample_take_ratio") is None or m.get("semantic_top1") is None:
            raise SystemExit(
                f"{run}: condition {c['name']!r} has no ratio or top-1 (an evaluation with one sample, or of a "
                "corpus without a manifest); evaluate with --samples 2 or more on a SeG-built corpus"
            )
        points.append(
            {
                "group": group,
                "run": run,
                "condition": c["name"],
                "ratio": float(m["sample_take_ratio"]),
                "top1": float(m["semantic_top1"]),
                "top5": float(m["semantic_top5"]),
                "fgd30": m.get("fgd_w30"),
            }
        )
    if not points:
        raise SystemExit(f"{run}: the report has no model condition; names: {[c['name'] for c in report['conditions']]}")
    return points


def natural_point(report: dict) -> dict:
    """N's top-1 / top-5 at a ratio of 1."""
    n = next((c["metrics"] for c in report["conditions"] if c["name"] == "N"), None)
    if n is None:
        raise SystemExit("the report has no condition N")
    return {"ratio": 1.0, "top1": float(n["semantic_top1"]), "top5": float(n["semantic_top5"])}


def within(points: list[dict], bars: tuple[float, float, float]) -> list[dict]:
    """The points meeting all three bars (ratio, top-1, top-5 at least)."""
    r, t1, t5 = bars
    return [p for p in points if p["ratio"] >= r and p["top1"] >= t1 and p["top5"] >= t5]


def plot(points: list[dict], natural: dict, bars: tuple[float, float, float], path: Path) -> Path:
    """The two panels (top-1 and top-5 against the ratio) as a PNG."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(11, 5.6), dpi=110)
    groups = list(dict.fromkeys(p["group"] for p in points))
    markers = "osD^v<>ph*"
    for ax, key, bar, title in zip(fig.subplots(1, 2), ("top1", "top5"), bars[1:], ("top-1", "top-5")):
        for i, g in enumerate(groups):
            pts = [p for p in points if p["group"] == g]
            ax.scatter(
                [p["ratio"] for p in pts], [p[key] for p in pts], marker=markers[i % len(markers)], s=28, label=g, alpha=0.85
            )
        ax.scatter([natural["ratio"]], [natural[key]], marker="*", s=160, color="black", label="natural take (N)")
        ax.axvline(bars[0], color="grey", ls="--", lw=1)
        ax.axhline(bar, color="grey", ls="--", lw=1)
        ax.set_xlabel("samples apart / two natural takes apart")
        ax.set_ylabel(f"semantic {title}")
        ax.set_xlim(0, max(1.15, max(p["ratio"] for p in points) + 0.05))
        ax.grid(alpha=0.3)
    handles, labels = fig.axes[0].get_legend_handles_labels()
    rows = -(-len(labels) // 3)
    fig.legend(handles, labels, loc="lower center", ncol=3, fontsize=8, frameon=False)  # below: no point hidden
    fig.tight_layout(rect=(0, 0.045 * rows + 0.02, 1, 1))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def table(points: list[dict]) -> str:
    """The points as a Markdown table, in the order given."""
    lines = ["| group | run | condition | ratio | top-1 | top-5 | FGD 30 |", "|---|---|---|---|---|---|---|"]
    for p in points:
        fgd = "" if p["fgd30"] is None else f"{p['fgd30']:.2f}"
        lines.append(
            f"| {p['group']} | {p['run']} | {p['condition']} | {p['ratio']:.3f} | {p['top1']:.3f} | {p['top5']:.3f} | {fgd} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="the PNG to write")
    ap.add_argument("groups", nargs="+", metavar="LABEL=EV[,EV...]")
    ap.add_argument("--bars", nargs=3, type=float, default=DEFAULT_BARS, metavar=("RATIO", "TOP1", "TOP5"))
    a = ap.parse_args(argv)
    points, natural = [], None
    for spec in a.groups:
        label, _, folders = spec.partition("=")
        if not folders:
            raise SystemExit(f"give LABEL=EV[,EV...], got {spec!r}")
        for f in folders.split(","):
            path = Path(f) / "report.json"
            if not path.is_file():
                raise SystemExit(f"{path} does not exist: give evaluate's --out folders")
            report = json.loads(path.read_text())
            where = (report.get("corpus"), report.get("split"))
            if natural is None:
                natural, first = natural_point(report), (where, path)
            elif where != first[0]:
                raise SystemExit(f"{path} evaluates {where}, {first[1]} {first[0]}: give evaluations of one corpus and split")
            points += report_points(report, label, Path(f).name)
    bars = tuple(a.bars)
    print(table(points))
    inside = within(points, bars)
    print(f"\n{len(inside)} of {len(points)} points meet ratio >= {bars[0]}, top-1 >= {bars[1]}, top-5 >= {bars[2]}")
    for p in inside:
        print(f"  {p['group']} {p['run']} {p['condition']}: {p['ratio']:.3f} / {p['top1']:.3f} / {p['top5']:.3f}")
    print(plot(points, natural, bars, a.out))


if __name__ == "__main__":
    main()
