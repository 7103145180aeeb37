"""The models the app offers: the shipped ones, then every model trained into the models folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cgvu import paths
from cgvu.app.settings import AppError, AppSettings

DEFAULT_LABEL = "default model"
PAPER_LABEL = "paper model"  # the shipped model of the paper's configuration (cgvu.paths.PAPER_CHECKPOINT)


# ----------------------------------------------------------------------------------------------
# Models
# ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ModelEntry:
    """One model the picker offers: its label, its model.pt, and whether it is the default model."""

    label: str  # what the picker shows and sends back
    path: Path
    is_default: bool = False


def list_models(settings: AppSettings) -> list[ModelEntry]:
    """The default model (when its file exists), then every model in the models folder, newest
    first: ``*.pt`` directly in it (except training checkpoints) and ``*/model.pt``, ``*/*/model.pt``.
    Hidden folders (half-written runs) are skipped."""
    out = []
    if settings.checkpoint.is_file():
        out.append(ModelEntry(DEFAULT_LABEL, settings.checkpoint, True))
    paper = paths.PAPER_CHECKPOINT
    if paper.is_file() and not (settings.checkpoint.is_file() and paper.resolve() == settings.checkpoint.resolve()):
        out.append(ModelEntry(PAPER_LABEL, paper))
    root = settings.models_dir
    if root.is_dir():
        found = [p for p in root.glob("*.pt") if p.name != "checkpoint.pt"]
        found += list(root.glob("*/model.pt")) + list(root.glob("*/*/model.pt"))
        seen = {e.path.resolve() for e in out}
        rows = []
        for p in found:
            rel = p.relative_to(root)
            if any(part.startswith(".") for part in rel.parts) or not p.is_file():
                continue
            if p.resolve() in seen:
                continue
            seen.add(p.resolve())
            label = rel.parent.as_posix() if p.name == "model.pt" else rel.as_posix()
            rows.append((p.stat().st_mtime, ModelEntry(label, p)))
        out += [e for _, e in sorted(rows, key=lambda r: (-r[0], r[1].label))]
    return out


def model_path(settings: AppSettings, label: str | None) -> Path:
    """The file of the model the picker named; AppError for anything not in the registry (the
    app never opens a path a user typed)."""
    models = list_models(settings)
    if not models:
        raise AppError(
            "no model is available: the shipped default model is missing and no model has been "
            "trained yet (train one in the Train tab)"
        )
    if not label:
        return models[0].path
    for e in models:
        if e.label == label:
            return e.path
    raise AppError(f"unknown model {label!r}; pick one from the list (press refresh if it was just trained)")


def model_card_path(checkpoint: Path) -> Path | None:
    """A shipped model's own card (cgvu.paths.MODEL_CARDS), else MODEL_CARD.md beside the checkpoint."""
    resolved = checkpoint.resolve()
    for shipped, card in paths.MODEL_CARDS.items():
        if shipped.resolve() == resolved:
            return card if card.is_file() else None
    p = checkpoint.parent / "MODEL_CARD.md"
    return p if p.is_file() else None
