"""The app's handlers: each takes the Gradio widgets' values and returns theirs (so tests call them
directly); every input is checked with cgvu.app, the work done by cgvu.pipeline, a training job
(cgvu.app.jobs) and cgvu.outputs, the same calls the CLI makes. ``app.py`` builds the page and
wires these to it."""

from __future__ import annotations

import contextlib
import random
import time

import gradio as gr

from cgvu import paths
from cgvu.app import cards, inputs, jobs, registry, safety, workdir
from cgvu.app.settings import AppSettings
from cgvu.config import MAX_SAMPLES, MAX_SEED
from cgvu.errors import UserError
from cgvu.eval.diagnostics import steering_effect
from cgvu.outputs import write as outputs
from cgvu.pipeline import Pipeline, load_model

EXAMPLES_DIR = paths.ASSETS / "examples"
SOURCES = jobs.SOURCES


@contextlib.contextmanager
def user_errors():
    """The user's errors (cgvu.errors.UserError: readable one-line messages) -> gr.Error; anything
    else is a bug and reaches gradio as one (a generic error on the page, its traceback in the log)."""
    try:
        yield
    except UserError as e:
        raise gr.Error(str(e), print_exception=False) from None


def examples() -> list[list[str]]:
    """The example clips: [speech file, its text] for each ``assets/examples/*.wav``."""
    out = []
    for wav in sorted(EXAMPLES_DIR.glob("*.wav")):
        txt = wav.with_suffix(".txt")
        out.append([str(wav), txt.read_text(encoding="utf-8").strip() if txt.is_file() else ""])
    return out


TEMPERATURE_SLIDER = (0.1, 3.0)  # the app's range; a model's own temperature outside it is clamped to it


class _Answer:
    """What the Generate tab shows for one request, as it fills in: the files, the 3D viewers and
    the words first (BVH and GLB written together: tens of ms), then the videos, then the heatmaps,
    the wrist picture and the zip. ``emit`` gives the outputs in the order of the page's wiring."""

    def __init__(self, result, folder, render: bool):
        self.result, self.folder, self.render = result, folder, render
        self.summary = outputs.write_outputs(result, folder, glb=True)
        self.timings = dict(self.summary["timings_s"])  # the pipeline's and the files', then this request's
        S = self.S = len(result.samples)
        self.bvhs = [str(folder / n) for n in self.summary["samples"]]
        self.glbs = [str(folder / n) for n in self.summary["glb"]]
        self.viewers = [
            gr.update(value=self.glbs[k], visible=True) if k < S else gr.update(value=None, visible="hidden")
            for k in range(MAX_SAMPLES)
        ]
        self.note = inputs.result_note(result)
        self.videos, self.heatmaps = [None] * MAX_SAMPLES, [None] * MAX_SAMPLES
        self.rows = [gr.update(visible=k < S and render) for k in range(MAX_SAMPLES)]
        self.zip = None
        self.sbs = gr.update(value=None, visible=render and S > 1)
        self.wrists = gr.update(value=None, visible=render)
        self.renders: dict = {"videos": [], "heatmaps": []} if render else {}

    def emit(self) -> tuple:
        """BVH files, zip, result.json, words, words note, stage times, side-by-side, wrists, 8
        videos, 8 heatmaps, 8 sample rows, GLB files, 8 viewers."""
        return (
            self.bvhs,
            self.zip,
            self.summary,
            inputs.words_rows(self.result),
            self.note,
            inputs.timing_rows(self.timings),
            self.sbs,
            self.wrists,
            *self.videos,
            *self.heatmaps,
            *self.rows,
            self.glbs,
            *self.viewers,
        )

    def settle_viewers(self) -> None:
        """The viewers have their files; later answers leave them be (a viewer sent its file again
        would load it again, and the figure the user is turning would jump back)."""
        self.viewers = [gr.update(visible=True if k < self.S else "hidden") for k in range(MAX_SAMPLES)]

    def render_videos(self) -> None:
        """Every sample's video and the side-by-side, from one rendering pass (about half the time
        of one by one), so they appear together: they are what the user waits for."""
        rendered = outputs.render_sample_videos(self.result, self.folder)
        for k in range(1, self.S + 1):
            self.videos[k - 1] = str(rendered[k - 1])
            self.renders["videos"].append(f"sample_{k}.mp4")
        if self.S > 1:
            self.sbs = gr.update(value=str(rendered[-1]), visible=True)
            self.renders["side_by_side"] = "side_by_side.mp4"

    def render_pictures(self) -> None:
        """The state heatmaps and the wrist picture."""
        for k, path in enumerate(outputs.render_heatmaps(self.result, self.folder), 1):
            self.heatmaps[k - 1] = str(path)
            self.renders["heatmaps"].append(path.name)
        self.wrists = gr.update(value=str(outputs.render_wrists(self.result, self.folder)), visible=True)
        self.renders["trajectories"] = "wrists.png"

    def finish(self) -> None:
        """result.json with the renders and the final times, and the zip of everything."""
        zip_path, self.summary = outputs.finish_outputs(self.folder, self.summary, self.renders, self.timings)
        self.zip = str(zip_path)


class CgvuApp:
    """The handlers. Each takes the widgets' values and returns theirs, so tests call them directly."""

    def __init__(self, settings: AppSettings):
        self.settings = settings
        self.trainer = jobs.TrainingManager()

    # -- models --------------------------------------------------------------------------------
    def model_labels(self) -> list[str]:
        """The model picker's names: the shipped models, then every trained or found model."""
        return [e.label for e in registry.list_models(self.settings)]

    def model_update(self, current: str | None = None):
        """The picker with the current model list, keeping ``current`` when it is still there."""
        labels = self.model_labels()
        value = current if current in labels else (labels[0] if labels else None)
        return gr.update(choices=labels, value=value)

    def default_temperature(self, label: str | None) -> float:
        """The sampling temperature a model uses when none is asked for, within the slider's range
        (0.5 when it cannot load): the slider starts at the first model's, so an API call that
        leaves it out samples as that model would, and moves to each model picked in the page."""
        try:
            t = load_model(registry.model_path(self.settings, label)).config.sampling_temperature
        except (ValueError, OSError):
            return 0.5
        return min(max(t, TEMPERATURE_SLIDER[0]), TEMPERATURE_SLIDER[1])

    def model_info(self, label: str | None):
        """Steering choices (modules, states) and the temperature default of the picked model."""
        try:
            m = load_model(registry.model_path(self.settings, label))
        except ValueError as e:
            return gr.update(choices=[], value=None), gr.update(choices=[], value=None), f"*{e}*", gr.skip()
        mc = m.config.model
        temp = gr.update(value=self.default_temperature(label), info=inputs.temperature_info(mc, m.config.train.temp_end))
        if not mc.use_states:
            note = "*This model was trained without states (ablation): there is no state to force.*"
            return gr.update(choices=[], value=None), gr.update(choices=[], value=None), note, temp
        mods = [str(i) for i in range(1, mc.n_modules + 1)]
        states = [str(i) for i in range(1, mc.n_states + 1)]
        return (
            gr.update(choices=mods, value=mods[0]),
            gr.update(choices=states, value=states[0]),
            f"{mc.n_modules} modules with {mc.n_states} states each.",
            temp,
        )

    def card(self, label: str | None):
        """The Model tab for ``label``: the card's markdown, its training-curve picture and figures."""
        try:
            with workdir.request_dir(self.settings, "card") as folder:
                md, curve, figures = cards.model_card(self.settings, label, folder)
        except ValueError as e:
            return f"*{e}*", None, gr.update(value=[], visible=False)
        return md, (str(curve) if curve else None), gr.update(value=figures, visible=bool(figures))

    # -- generation ----------------------------------------------------------------------------
    @staticmethod
    def new_seed() -> int:
        """A random seed in 0 .. MAX_SEED."""
        return random.SystemRandom().randrange(MAX_SEED + 1)

    def generate(
        self,
        audio,
        text,
        transcript,
        model,
        seed,
        samples,
        temperature,
        render=True,
        bvh_fps=20,
        target_skeleton=None,
        joint_map=None,
        progress=gr.Progress(),
    ):
        """Generate; yields the BVH and GLB files, the 3D viewers and the words first, then each rendered
        video as it is done.

        Outputs: BVH files, zip, result.json, words table, words note, timings table, side-by-side
        video, wrists picture, 8 videos, 8 heatmaps, the 8 sample rows' visibility (not in the API),
        then the GLB files and the 8 3D viewers (each sample's GLB)."""
        t_click = time.perf_counter()
        with user_errors():
            req = inputs.make_request(
                self.settings,
                audio,
                text,
                transcript,
                model,
                seed,
                samples,
                temperature,
                bvh_fps=bvh_fps,
                target_skeleton=target_skeleton,
                joint_map=joint_map,
            )
            progress(0.0, desc="loading the model")
            result = Pipeline(req.checkpoint).generate(req, progress=lambda f, msg: progress(0.5 * f, desc=msg))
            root = workdir.claim_request_dir(self.settings)
        try:  # the folder is this request's until the last output is sent (workdir)
            with user_errors():
                answer = _Answer(result, root / "result", bool(render))
            if result.words_source == "estimated":
                gr.Warning(result.words_note)
            answer.timings["first_result"] = time.perf_counter() - t_click
            yield answer.emit()
            answer.settle_viewers()
            t_render = time.perf_counter()
            if render:
                S = len(result.samples)
                progress(0.6, desc=f"rendering {S} sample video(s)" + (" and the side-by-side video" if S > 1 else ""))
                answer.render_videos()
                answer.timings["first_video"] = time.perf_counter() - t_click
                yield answer.emit()
                progress(0.9, desc="drawing the state heatmaps")
                answer.render_pictures()
            answer.timings["render"] = time.perf_counter() - t_render
            answer.timings["total"] = time.perf_counter() - t_click
            answer.finish()
            yield answer.emit()
        finally:
            workdir.release_request_dir(root)

    def steer(self, audio, text, transcript, model, seed, temperature, module, state, start_s, end_s, progress=gr.Progress()):
        """Sample 1 with and without a forced state, same seed: a side-by-side video (unforced left,
        forced right), both heatmaps, the forced BVH and a note on how much the motion changed."""
        with user_errors():
            force = inputs.parse_force(module, state, start_s, end_s)
            req = inputs.make_request(self.settings, audio, text, transcript, model, seed, 1, temperature)
            pipe = Pipeline(req.checkpoint)
            progress(0.05, desc="sampling without forcing")
            plain = pipe.generate(req)
            progress(0.25, desc=f"sampling with module {module} forced to state {state}")
            req.force = [force]
            forced = pipe.generate(req)
            root = workdir.claim_request_dir(self.settings, "steer")
        try:  # the folder is this request's until it is answered (workdir)
            with user_errors():
                outputs.write_outputs(plain, root / "unforced")
                outputs.write_outputs(forced, root / "forced")
            progress(0.45, desc="rendering the comparison")
            video = outputs.render_side_by_side(
                plain,
                root,
                labels=["unforced", f"forced M{module} S{state}"],
                name="unforced_vs_forced.mp4",
                samples=[plain.samples[0], forced.samples[0]],
            )
            h0 = outputs.render_heatmap(plain, 1, root / "unforced", title="state selection, sample 1, unforced")
            h1 = outputs.render_heatmap(
                forced, 1, root / "forced", title=f"state selection, sample 1, module {module} forced to state {state}"
            )
            effect = steering_effect(plain.samples[0], forced.samples[0], force, forced.fps, pipe.model.skeleton.names)
            note = inputs.steer_note(force, plain.seed, effect, pipe.model.info.get("take_distance_cm"))
            return str(video), str(h0), str(h1), str(root / "forced" / "sample_1.bvh"), note
        finally:
            workdir.release_request_dir(root)

    # -- training ------------------------------------------------------------------------------
    def corpus_updates(self):
        """The Train tab's corpus and SeG folder pickers, listed again from the data root."""
        root = self.settings.data_root
        return gr.update(choices=safety.list_corpora(root)), gr.update(choices=safety.list_seg_folders(root))

    def start_training(
        self,
        source,
        corpus_folder,
        zip_file,
        seg_folder,
        epochs,
        batch_size,
        lr_g,
        lr_d,
        seed,
        activation,
        use_states,
        residual,
        use_gan,
        hidden,
        steps_per_epoch,
        rollout,
        run_name,
        configuration="default",
        progress=gr.Progress(),
    ):
        """Start a training job in the background from the Train tab's settings on top of the named
        ``configuration``; returns the job's status (an error if a job is running or an input is bad)."""
        s = self.settings
        with user_errors():
            cfg = jobs.training_config(
                epochs,
                batch_size,
                lr_g,
                lr_d,
                seed,
                activation,
                use_states,
                residual,
                use_gan,
                hidden,
                steps_per_epoch,
                rollout,
                configuration=configuration,
            )
            self.trainer.ensure_idle()
            plan = jobs.plan_training(
                s, source, cfg, run_name, corpus_folder=corpus_folder, zip_file=zip_file, seg_folder=seg_folder, progress=progress
            )
            st = self.trainer.start(plan)
        return jobs.status_markdown(st)

    def stop_training(self):
        """Ask the running job to stop after its current epoch (the last finished epoch's model is kept)."""
        if not self.trainer.stop():
            return "No training job is running."
        return jobs.status_markdown(self.trainer.snapshot())

    def poll(self, last_version, known_models, current_model):
        """Timer tick: status, curves, table and (when a model appeared) the model picker."""
        st = self.trainer.snapshot()
        if st.version == last_version:
            return (gr.skip(),) * 8
        plot = None
        if st.rows:  # drawn once per finished epoch, whatever the number of sessions polling
            path = self.settings.work_dir / "training" / st.run / f"curves_{len(st.rows)}.png"
            plot = str(path if path.is_file() else jobs.loss_plot(st.rows, path, f"{st.run}: training curves"))
        labels = self.model_labels()
        picker = gr.skip() if labels == known_models else self.model_update(current_model)
        return (
            jobs.status_markdown(st),
            plot if plot else gr.skip(),
            jobs.loss_table(st.rows),
            picker,
            gr.update(interactive=not st.running),
            gr.update(interactive=st.running),
            st.version,
            labels,
        )

    def on_load(self, current_model):
        """What a page that opens gets: the model picker, the corpus pickers and the known model names."""
        corpora, segs = self.corpus_updates()
        return self.model_update(current_model), corpora, segs, self.model_labels()
