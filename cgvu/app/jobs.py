"""Training from the app: the Train tab's settings as a Config, the corpus source, and the one
background training job (TrainingManager) with its status, table and curves."""

from __future__ import annotations

import logging
import shutil
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from cgvu.app.safety import check_corpus, corpus_in, extract_zip, is_corpus_folder, is_seg_folder, resolve_in_root, safe_name
from cgvu.app.settings import AppError
from cgvu.config import ACTIVATIONS, MAX_SEED, PRESETS, Config, preset

log = logging.getLogger(__name__)


# ----------------------------------------------------------------------------------------------
# Training settings
# ----------------------------------------------------------------------------------------------
def preset_controls(configuration: str) -> dict:
    """The Train tab's settings as a named configuration has them (the tab shows these when the
    configuration is picked, so that Start trains that configuration unless a value is changed):
    ``training_config(configuration=c, **preset_controls(c))`` is ``preset(c)``."""
    if configuration not in PRESETS:
        raise AppError(f"configuration must be one of {', '.join(PRESETS)}, got {configuration!r}")
    cfg = preset(configuration)
    m, t = cfg.model, cfg.train
    return {
        "epochs": t.epochs,
        "batch_size": t.batch_size,
        "lr_g": t.lr_g,
        "lr_d": t.lr_d,
        "seed": t.seed,
        "activation": m.activation,
        "use_states": m.use_states,
        "residual": m.residual,
        "use_gan": t.use_gan,
        "hidden": m.hidden,
        "steps_per_epoch": t.steps_per_epoch,
        "rollout": t.rollout,
    }


def training_config(
    epochs,
    batch_size,
    lr_g,
    lr_d,
    seed,
    activation,
    use_states,
    residual,
    use_gan,
    hidden=None,
    steps_per_epoch=None,
    rollout=None,
    configuration="default",
) -> Config:
    """The Train tab's settings on top of a named configuration, as a Config (AppError naming the bad value)."""
    if configuration not in PRESETS:
        raise AppError(f"configuration must be one of {', '.join(PRESETS)}, got {configuration!r}")

    def whole(name, v, lo, hi):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise AppError(f"{name} must be a whole number, got {v!r}") from None
        if not f.is_integer() or not lo <= f <= hi:
            raise AppError(f"{name} must be a whole number from {lo} to {hi}, got {v!r}")
        return int(f)

    def rate(name, v):
        try:
            f = float(v)
        except (TypeError, ValueError):
            raise AppError(f"{name} must be a number, got {v!r}") from None
        if not 0 < f < 1:
            raise AppError(f"{name} must be between 0 and 1, got {v!r}")
        return f

    if activation not in ACTIVATIONS:
        raise AppError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    sets = [
        f"train.epochs={whole('epochs', epochs, 1, 10000)}",
        f"train.batch_size={whole('batch size', batch_size, 1, 4096)}",
        f"train.lr_g={rate('generator learning rate', lr_g)!r}",
        f"train.lr_d={rate('discriminator learning rate', lr_d)!r}",
        f"train.seed={whole('seed', seed, 0, MAX_SEED)}",
        f"model.activation={activation}",
        f"model.use_states={str(bool(use_states)).lower()}",
        f"model.residual={str(bool(residual)).lower()}",
        f"train.use_gan={str(bool(use_gan)).lower()}",
    ]
    if hidden not in (None, ""):
        sets.append(f"model.hidden={whole('hidden size', hidden, 8, 4096)}")
    if steps_per_epoch not in (None, ""):
        sets.append(f"train.steps_per_epoch={whole('steps per epoch', steps_per_epoch, 0, 10**7)}")
    if rollout not in (None, ""):
        sets.append(f"train.rollout={whole('rollout frames', rollout, 1, 1000)}")
    cfg = preset(configuration).with_overrides(sets)
    if cfg.train.rollout < cfg.model.disc_frames:
        raise AppError(
            f"rollout frames must be at least {cfg.model.disc_frames} (the discriminator's window), got {cfg.train.rollout}"
        )
    return cfg


def _file_digest(path: Path) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ----------------------------------------------------------------------------------------------
# The training job: one at a time, in a background thread
# ----------------------------------------------------------------------------------------------
@dataclass
class TrainPlan:
    """What a training job from the app does: the corpus (or SeG release to build one from), config and run folder."""

    out_dir: Path  # the new run folder (its model.pt appears in the picker)
    config: Config
    corpus_dir: Path | None = None  # a checked GENEA-layout corpus ...
    seg_dir: Path | None = None  # ... or a SeG release to build one from first, into seg_corpus_dir
    seg_corpus_dir: Path | None = None
    corpus_label: str = ""


@dataclass
class JobState:
    """A training job's progress as the app shows it; copied out by :meth:`TrainingManager.snapshot`."""

    run: str = ""
    phase: str = "idle"  # idle | building corpus | preprocessing | training | finished | stopped | failed
    message: str = ""
    epoch: int = 0  # epochs finished
    epochs: int = 0
    step: int = 0  # steps done in the current epoch
    steps_per_epoch: int | None = None
    rows: list[dict] = field(default_factory=list)
    model: str | None = None  # model.pt, once one exists
    started: float | None = None
    finished: float | None = None
    version: int = 0

    @property
    def running(self) -> bool:
        """True while the job has not finished, stopped or failed."""
        return self.phase in ("starting", "building corpus", "preprocessing", "training")


class TrainingManager:
    """Runs one training job at a time in a daemon thread; everything else reads snapshots.

    A stop is a request: the trainer checks it before every step and, on a stop, keeps the model of
    the last finished epoch (written atomically at that epoch's end), so a stop or a crash never
    leaves a broken model.pt."""

    def __init__(self):
        self._lock = threading.Lock()
        self._state = JobState()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def snapshot(self) -> JobState:
        """A copy of the current job state, safe to read from any thread."""
        with self._lock:
            s = self._state
            return replace(s, rows=list(s.rows))

    def _update(self, **kw):
        with self._lock:
            for k, v in kw.items():
                setattr(self._state, k, v)
            self._state.version += 1

    def _refuse_if_running(self):
        s = self._state
        if s.running:
            raise AppError(
                f"a training job is already running ({s.run}: {s.phase}"
                f"{f', epoch {s.epoch + 1}/{s.epochs}' if s.phase == 'training' else ''}); "
                "wait for it to finish or stop it first"
            )

    def ensure_idle(self) -> None:
        """AppError when a job is running (checked again, atomically, by ``start``)."""
        with self._lock:
            self._refuse_if_running()

    def start(self, plan: TrainPlan) -> JobState:
        """Start ``plan`` in a background thread and return its first state; refuses while a job is running."""
        with self._lock:
            self._refuse_if_running()
            self._stop.clear()
            self._state = JobState(
                run=plan.out_dir.name,
                phase="starting",
                epochs=plan.config.train.epochs,
                started=time.time(),
                version=self._state.version + 1,
                message=f"corpus: {plan.corpus_label}",
            )
            self._thread = threading.Thread(target=self._run, args=(plan,), name=f"train-{plan.out_dir.name}", daemon=True)
            self._thread.start()
            return replace(self._state, rows=[])

    def stop(self) -> bool:
        """Ask the running job to stop; False when none runs."""
        with self._lock:
            if not self._state.running:
                return False
            self._stop.set()
            self._state.message = {
                "building corpus": "stopping when the corpus build ends (it cannot be interrupted) ...",
                "preprocessing": "stopping when preprocessing ends (it cannot be interrupted; training will not start) ...",
            }.get(self._state.phase, "stopping after the current step ...")
            self._state.version += 1
            return True

    def wait(self, timeout: float | None = None) -> JobState:
        """Wait up to ``timeout`` seconds (None: until it ends) for the job's thread; returns the state then."""
        t = self._thread
        if t is not None:
            t.join(timeout)
        return self.snapshot()

    def _should_stop(self) -> bool:
        with self._lock:
            st = self._state
            if st.phase != "training":
                st.phase = "training"
                st.message = ""
            st.step += 1
            st.version += 1
        return self._stop.is_set()

    def _on_epoch(self, row: dict):
        with self._lock:
            st = self._state
            st.rows.append(dict(row))
            st.epoch = int(row["epoch"])
            if st.steps_per_epoch is None:
                st.steps_per_epoch = st.step
            st.step = 0
            st.version += 1

    def _run(self, plan: TrainPlan):
        from cgvu.train import train

        model = plan.out_dir / "model.pt"
        try:
            corpus = plan.corpus_dir
            if plan.seg_dir is not None:
                corpus = plan.seg_corpus_dir
                if (corpus / "build_report.json").is_file() and is_corpus_folder(corpus):
                    self._update(message=f"using the corpus built before from this SeG folder ({corpus.name})")
                else:
                    from cgvu.corpus.seg import build_seg_corpus

                    self._update(
                        phase="building corpus",
                        message=f"building {corpus.name} from {plan.seg_dir.name} "
                        "(speech synthesis and alignment of every take: minutes)",
                    )
                    # workers=1: worker processes would re-import the app's main module
                    build_seg_corpus(plan.seg_dir, corpus, progress=False, workers=1)
                if self._stop.is_set():
                    self._update(phase="stopped", message="stopped before training started", finished=time.time())
                    return
            self._update(phase="preprocessing", message="computing the corpus features (cached for later runs)")
            train(corpus, plan.out_dir, plan.config, progress=False, on_epoch=self._on_epoch, should_stop=self._should_stop)
            st = self.snapshot()
            stopped = self._stop.is_set()
            msg = (
                f"stopped; the model of epoch {st.epoch} is kept"
                if stopped and st.epoch
                else "stopped before the first epoch finished: no model was saved"
                if stopped
                else f"finished {st.epoch} epochs"
            )
            self._update(
                phase="stopped" if stopped else "finished",
                message=msg,
                finished=time.time(),
                model=str(model) if model.is_file() else None,
            )
        except Exception as e:  # noqa: BLE001 - the thread's outcome must reach the user, whatever it is
            log.exception("training job %s failed", plan.out_dir.name)
            kept = f"; the model of epoch {self.snapshot().epoch} is kept" if model.is_file() else ""
            self._update(
                phase="failed",
                message=f"{type(e).__name__}: {e}{kept}",
                finished=time.time(),
                model=str(model) if model.is_file() else None,
            )


def status_markdown(st: JobState) -> str:
    """A job state as a few lines of Markdown: phase, epoch and step, the last epoch's losses, seconds taken."""
    if st.phase == "idle":
        return "No training job has run since the app started."
    head = f"**{st.run}**: {st.phase}"
    if st.phase == "training":
        steps = f"/{st.steps_per_epoch}" if st.steps_per_epoch else ""
        head += f", epoch {min(st.epoch + 1, st.epochs)}/{st.epochs}, step {st.step}{steps}"
    elif st.epoch:
        head += f", {st.epoch}/{st.epochs} epochs"
    lines = [head]
    if st.rows:
        r = st.rows[-1]
        val = float(r.get("val_mse", float("nan")))
        val_text = f"val MSE {val:.4f}" if np.isfinite(val) else "no validation split"
        lines.append(f"last epoch {r['epoch']}: loss {r['train_loss']:.4f}, train MSE {r['train_mse']:.4f}, {val_text}")
    if st.message:
        lines.append(st.message)
    if st.started:
        end = st.finished or time.time()
        lines.append(f"{end - st.started:.0f} s {'so far' if st.running else 'in all'}")
    return "  \n".join(lines)


LOSS_COLUMNS = ("epoch", "train_loss", "train_mse", "val_mse", "entropy", "g_adv", "d_loss", "temperature", "seconds")


def loss_table(rows: list[dict]) -> list[list]:
    """History rows -> table rows of :data:`LOSS_COLUMNS`, rounded to 5 decimals."""
    return [[round(float(r[c]), 5) if c != "epoch" else int(r[c]) for c in LOSS_COLUMNS] for r in rows]


def loss_plot(rows: list[dict], path: Path, title: str) -> Path | None:
    """Training curves of ``rows`` as a PNG at ``path``; None when there are no rows yet."""
    from cgvu.outputs import plots

    if not rows:
        return None
    return plots.training_curves(rows, path, title=title)


SOURCES = (
    "GENEA-layout folder under the data root",
    "uploaded zip of a GENEA-layout corpus",
    "SeG folder under the data root (builds a corpus first)",
)


def plan_training(
    settings, source: str, cfg: Config, run_name: str, corpus_folder=None, zip_file=None, seg_folder=None, progress=None
) -> TrainPlan:
    """The Train tab's corpus choice (one of ``SOURCES``) checked and turned into a TrainPlan: a
    folder under the data root, an uploaded zip (extracted under ``uploads/NAME-DIGEST``, one
    folder per zip content, so the same zip again reuses it; removed again when it is refused) or a
    SeG release (built into ``<folder>_corpus`` beside it when the job starts)."""
    s = settings
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out_dir = s.models_dir / f"{safe_name(run_name)}-{stamp}"
    if source == SOURCES[0]:
        corpus = resolve_in_root(s.data_root, corpus_folder, "corpus folder")
        desc = check_corpus(corpus)
        return TrainPlan(out_dir, cfg, corpus_dir=corpus, corpus_label=f"{corpus_folder}: {desc}")
    if source == SOURCES[1]:
        if not zip_file:
            raise AppError("upload a zip of a GENEA-layout corpus first")
        if progress is not None:
            progress(0.1, desc="extracting the zip")
        uploads = s.data_root / "uploads"
        uploads.mkdir(parents=True, exist_ok=True)
        # one folder per zip content: the same zip uploaded again reuses its extraction (and the
        # feature cache inside it) instead of piling up another copy
        dest = uploads / f"{safe_name(Path(zip_file).stem, 'corpus')}-{_file_digest(Path(zip_file))[:12]}"
        reused = dest.exists()
        if not reused:
            extract_zip(Path(zip_file), dest, s.zip_max_bytes, s.zip_max_files)
        try:
            corpus = corpus_in(dest)
            desc = check_corpus(corpus)
        except ValueError:
            # a refused upload leaves nothing behind; an earlier extraction broken since is made again
            shutil.rmtree(dest, ignore_errors=True)
            if not reused:
                raise
            return plan_training(settings, source, cfg, run_name, corpus_folder, zip_file, seg_folder, progress)
        label = f"uploaded, in uploads/{dest.name}: {desc}" + (" (this zip's earlier extraction)" if reused else "")
        return TrainPlan(out_dir, cfg, corpus_dir=corpus, corpus_label=label)
    if source == SOURCES[2]:
        seg = resolve_in_root(s.data_root, seg_folder, "SeG folder")
        if not is_seg_folder(seg):
            raise AppError(f"{seg_folder!r} is not a SeG release (needs bvh/ and SeG_list.xlsx)")
        built = seg.parent / f"{seg.name}_corpus"
        return TrainPlan(
            out_dir, cfg, seg_dir=seg, seg_corpus_dir=built, corpus_label=f"built from SeG folder {seg_folder} into {built.name}"
        )
    raise AppError(f"choose where the corpus comes from, one of {SOURCES}")
