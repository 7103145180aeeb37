"""Model cards: what the app shows for a picked model, from its checkpoint and MODEL_CARD.md."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

from cgvu.app.jobs import loss_plot
from cgvu.app.registry import model_card_path, model_path
from cgvu.app.settings import AppSettings

# ----------------------------------------------------------------------------------------------
# Model card
# ----------------------------------------------------------------------------------------------
_IMAGE_RE = re.compile(r"!\[([^\]]*)\]\(([^)\s]+)\)")


def _table(d: dict) -> str:
    rows = "\n".join(f"| `{k}` | {v} |" for k, v in d.items())
    return "| setting | value |\n|---|---|\n" + rows


def _two_tables(model: dict, train: dict) -> str:
    """The model and train settings side by side in one four-column table."""
    m, t = list(model.items()), list(train.items())
    rows = []
    for i in range(max(len(m), len(t))):
        a = f"`model.{m[i][0]}` | {m[i][1]}" if i < len(m) else " | "
        b = f"`train.{t[i][0]}` | {t[i][1]}" if i < len(t) else " | "
        rows.append(f"| {a} | {b} |")
    return "| model setting | value | training setting | value |\n|---|---|---|---|\n" + "\n".join(rows)


def model_card(settings: AppSettings, label: str, out_dir: Path) -> tuple[str, Path | None, list[tuple[str, str]]]:
    """(markdown, loss-curve PNG or None, [(figure path, caption)]) for the picked model, from its
    checkpoint (training data, config, history) and a MODEL_CARD.md beside it, when there is one."""
    from cgvu.pipeline import load_model

    path = model_path(settings, label)
    m = load_model(path)
    info, cfg = m.info, m.config
    out_dir.mkdir(parents=True, exist_ok=True)
    hist = info.get("history") or []
    lines = [
        f"## {label}",
        f"File `{path.name}` ({path.stat().st_size / 1e6:.1f} MB), "
        f"{info.get('epochs_trained', len(hist))} epochs trained, "
        f"{sum(v.numel() for v in m.generator.parameters()) / 1e6:.2f} M generator parameters, "
        f"skeleton of {m.skeleton.n_joints} joints.",
    ]
    lic = info.get("license")
    build = info.get("corpus_build") or {}
    if not lic and "seg_dir" in build:
        lic = (
            "non-commercial research use only: trained on data built from the MOCCA SeG dataset, "
            "whose license forbids commercial use and redistribution"
        )
    lines += ["", f"**License:** {lic or 'not recorded in the checkpoint; the training data license applies'}"]
    lines += ["", "### Training data", f"Corpus `{info.get('corpus', '?')}`."]
    splits = info.get("splits") or {}
    if splits:
        lines += ["", "| split | recordings | minutes |", "|---|---|---|"]
        lines += [f"| {k} | {v.get('recordings')} | {v.get('minutes')} |" for k, v in splits.items()]
    if build:
        keep = {k: v for k, v in build.items() if not isinstance(v, (dict, list)) and k not in ("seg_dir", "out_dir")}
        if keep:
            lines += ["", "Corpus build:", "", _table(keep)]
    if hist:
        last = hist[-1]
        lines += [
            "",
            "### Curves",
            f"Last epoch {last.get('epoch')}: train MSE {last.get('train_mse', float('nan')):.4f}, "
            f"validation MSE {last.get('val_mse', float('nan')):.4f} (the curves are drawn above).",
        ]
    lines += ["", "### Config", "", _two_tables(cfg.model.__dict__, cfg.train.__dict__)]
    figures = []
    card = model_card_path(path)
    if card is not None:
        text = card.read_text(encoding="utf-8")
        for alt, ref in _IMAGE_RE.findall(text):
            src = (card.parent / ref).resolve()
            if src.is_file() and src.is_relative_to(card.parent.resolve()) and src.suffix.lower() in (".png", ".jpg"):
                dst = out_dir / f"card_{len(figures)}{src.suffix.lower()}"
                shutil.copyfile(src, dst)
                figures.append((str(dst), alt or src.name))
        text = _IMAGE_RE.sub(lambda mt: f"*(figure: {mt.group(1) or mt.group(2)}, shown below)*", text)
        lines += ["", "---", f"### {card.name}", "", text]
    else:
        from cgvu import train as train_mod

        decisions = train_mod.DECISIONS  # a constant, not the docstring: it holds under python -OO too
        lines += ["", "### Decisions where the paper is silent or ambiguous (from cgvu.train)", "", decisions.strip()]
    curve = loss_plot(hist, out_dir / "curves.png", f"{label}: training curves") if hist else None
    return "\n".join(lines), curve, figures
