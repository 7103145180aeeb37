"""The app in a real headless Chromium (Playwright + Debian's /usr/bin/chromium): generate from an
uploaded speech file, see the videos and heatmaps, download a BVH, steer a state, train a tiny model
and generate with it. Screenshots go to test-artifacts/ (git-ignored)."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path

import pytest

os.environ.setdefault("CGVU_MODELS_DIR", tempfile.mkdtemp(prefix="cgvu-test-models-"))
os.environ.setdefault("CGVU_DATA_ROOT", tempfile.mkdtemp(prefix="cgvu-test-data-"))

pytestmark = pytest.mark.browser

CHROMIUM = "/usr/bin/chromium"
ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
    "--disable-sync",
    "--disable-quic",
]
from tests.app_server import launched_app  # noqa: E402

ARTIFACTS = Path(__file__).resolve().parent.parent / "test-artifacts"


@pytest.fixture(scope="module")
def server(tmp_path_factory, tiny_model, tiny_corpus):
    base = tmp_path_factory.mktemp("browser")
    shutil.copytree(tiny_corpus, base / "data" / "tiny", ignore=shutil.ignore_patterns(".cgvu_cache"))
    with launched_app(base, tiny_model) as (url, demo):
        yield url, demo


@pytest.fixture(scope="module")
def browser():
    if not Path(CHROMIUM).is_file():
        pytest.skip(f"{CHROMIUM} not found (apt-get install chromium)")
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
        yield b
        b.close()


@pytest.fixture
def page(browser, server):
    ctx = browser.new_context(viewport={"width": 1400, "height": 1000}, accept_downloads=True)
    pg = ctx.new_page()
    pg.set_default_timeout(120_000)
    pg.goto(server[0])
    pg.get_by_role("button", name="Generate", exact=True).wait_for()
    yield pg
    ctx.close()


def shot(page, name: str) -> None:
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / f"{name}.png"), full_page=True)


def fill_number(page, elem_id: str, value) -> None:
    """Type ``value`` into a gr.Number as a user does, and wait until the box holds it (under load
    a bare fill() was once lost before the next click read the form)."""
    from playwright.sync_api import expect

    box = page.locator(f"#{elem_id} input[type=number]").first
    box.click()
    box.press("Control+A")
    box.press_sequentially(str(value))
    box.press("Tab")
    expect(box).to_have_value(str(value))


def pick(page, elem_id: str, option: str) -> None:
    """Choose ``option`` in a gr.Dropdown by typing it and clicking the listed option."""
    box = page.locator(f"#{elem_id} input").first
    box.click()
    box.fill(option)
    page.locator(f"#{elem_id}").get_by_role("option", name=option, exact=True).click()


def video_ready(page, selector: str, timeout_ms: float = 180_000) -> dict:
    """Wait until the <video> under ``selector`` has loaded its metadata; return its size and length."""
    page.wait_for_function(
        f"""() => {{ const v = document.querySelector({selector!r} + ' video');
                                       return v && v.readyState >= 1 && v.duration > 0; }}""",
        timeout=timeout_ms,
    )
    return page.evaluate(f"""() => {{ const v = document.querySelector({selector!r} + ' video');
                                     return {{w: v.videoWidth, h: v.videoHeight, d: v.duration, src: v.currentSrc}}; }}""")


def image_ready(page, selector: str, timeout_ms: float = 180_000) -> dict:
    page.wait_for_function(
        f"""() => {{ const i = document.querySelector({selector!r} + ' img');
                                       return i && i.complete && i.naturalWidth > 0; }}""",
        timeout=timeout_ms,
    )
    return page.evaluate(f"""() => {{ const i = document.querySelector({selector!r} + ' img');
                                     return {{w: i.naturalWidth, h: i.naturalHeight}}; }}""")


def generate(page, wav: Path, text: str, seed: int, samples: int) -> None:
    page.locator("#speech input[type=file]").set_input_files(str(wav))
    page.locator("#speech [data-testid^=waveform]").first.wait_for()
    page.locator("#text textarea").fill(text)
    fill_number(page, "seed", seed)
    fill_number(page, "samples", samples)
    page.get_by_role("button", name="Generate", exact=True).click()


def download_bvh(page, name: str, dest: Path):
    from cgvu import bvh

    link = page.locator(f"#bvh-files a[download='{name}']").first
    link.wait_for()
    with page.expect_download() as dl:
        link.click()
    path = dest / name
    dl.value.save_as(str(path))
    return bvh.read(path)


def test_generate_see_videos_and_heatmaps_download_a_bvh(page, speech_clip, tmp_path):
    from cgvu import timeline
    from cgvu.speech import audio

    wav, text = speech_clip
    page.get_by_role("button", name="Generate", exact=True).click()  # no speech yet: a readable error
    page.get_by_text("no speech given").first.wait_for()
    shot(page, "error_no_speech")
    generate(page, wav, text, seed=5, samples=2)  # ... and the app stays usable
    for k in (1, 2):
        v = video_ready(page, f"#video-{k}")
        assert v["w"] >= 200 and v["h"] >= 200 and v["d"] > 3
        assert image_ready(page, f"#heatmap-{k}")["w"] > 400
    assert not page.locator("#video-3").is_visible()
    sbs = video_ready(page, "#side-by-side")
    assert sbs["w"] > sbs["h"]  # two views next to each other
    image_ready(page, "#wrists")
    page.locator("#zip-file a[download='cgvu_result.zip']").wait_for()
    n = timeline.n_frames(len(audio.load(wav)), audio.SAMPLE_RATE)
    motion = download_bvh(page, "sample_2.bvh", tmp_path)
    assert motion.n_frames == n and abs(motion.frame_time - 0.05) < 1e-9
    words = page.locator("text=aligned").first
    assert words.is_visible()
    shot(page, "generate")


def test_force_a_state_and_see_a_different_sample(page, speech_clip, tmp_path):
    wav, text = speech_clip
    generate(page, wav, text, seed=5, samples=1)
    video_ready(page, "#video-1")
    page.get_by_text("Steer a state").click()
    pick(page, "steer-module", "2")
    pick(page, "steer-state", "4")
    fill_number(page, "steer-from", 1.0)
    fill_number(page, "steer-to", 3.0)
    page.get_by_role("button", name="Force and regenerate").click()
    v = video_ready(page, "#compare")
    assert v["w"] > v["h"]
    image_ready(page, "#heat-unforced")
    image_ready(page, "#heat-forced")
    note = page.locator("#steer-note")
    note.get_by_text("differs from").wait_for()
    assert "module 2 to state 4" in note.inner_text()
    page.locator("#forced-bvh a[download='sample_1.bvh']").wait_for()
    page.locator("#compare").scroll_into_view_if_needed()
    shot(page, "steer")


def test_train_a_tiny_model_watch_it_and_generate_with_it(page, server, speech_clip, tmp_path):
    from app import SOURCES
    from cgvu import checkpoint
    from cgvu.app import registry

    page.get_by_role("tab", name="Train").click()
    page.get_by_label(SOURCES[1]).check()  # the zip upload replaces the folder picker ...
    page.locator("#corpus-zip").wait_for()
    assert not page.locator("#corpus-folder").is_visible()
    page.get_by_label(SOURCES[0]).check()  # ... and back
    pick(page, "corpus-folder", "tiny")
    fill_number(page, "epochs", 2)
    fill_number(page, "batch-size", 8)
    page.get_by_text("Advanced").click()
    fill_number(page, "hidden", 32)
    fill_number(page, "steps", 3)
    fill_number(page, "rollout", 10)
    page.locator("#run-name textarea, #run-name input").first.fill("browser")
    page.get_by_role("button", name="Start training").click()
    status = page.locator("#train-status")
    status.get_by_text("browser-").wait_for()
    status.get_by_text("finished 2 epochs").wait_for(timeout=300_000)
    image_ready(page, "#loss-plot")
    shot(page, "train")

    page.get_by_role("tab", name="Generate").click()
    picker = page.locator("#model-picker input").first
    picker.click()
    option = page.get_by_role("option").filter(has_text="browser-")
    option.first.wait_for()
    name = option.first.inner_text().strip()
    option.first.click()
    page.locator("#render input").uncheck()
    generate(page, speech_clip[0], speech_clip[1], seed=1, samples=1)
    motion = download_bvh(page, "sample_1.bvh", tmp_path)
    assert motion.n_frames > 50
    app = server[1].cgvu
    newest = max((app.settings.work_dir / "outputs").glob("*-gen-*/result/result.json"), key=lambda p: p.stat().st_mtime)
    used = json.loads(newest.read_text())["checkpoint"]
    assert used == str(registry.model_path(app.settings, name)) and name in used
    assert checkpoint.load(used).config.model.hidden == 32
    page.get_by_role("tab", name="Model").click()
    page.locator("#model-card").get_by_text(name).first.wait_for()
    page.locator("#card-curve").scroll_into_view_if_needed()  # images load lazily, when in view
    assert image_ready(page, "#card-curve")["w"] > 800
    page.locator("#model-card").scroll_into_view_if_needed()
    shot(page, "model_card")


def test_an_example_fills_the_speech_and_its_text(page):
    from cgvu import paths

    text = (paths.ASSETS / "examples" / "turn_around.txt").read_text().strip()
    page.get_by_text("turn_around.wav").first.click()
    page.locator("#speech [data-testid^=waveform]").first.wait_for()
    page.wait_for_function(f"() => document.querySelector('#text textarea').value === {text!r}")


def canvas_picture(page, elem_id: str):
    """The viewer's canvas as a grey-level array, once the figure is on it (the bones are far darker
    than the viewer's light background)."""
    import io
    import time

    import numpy as np
    from PIL import Image

    canvas = page.locator(f"#{elem_id} canvas")
    canvas.wait_for()
    deadline = time.monotonic() + 60
    while True:
        img = np.asarray(Image.open(io.BytesIO(canvas.screenshot())).convert("L"), dtype=float)
        img = img[img.shape[0] // 8 :]  # below the label and the buttons drawn over the canvas
        if np.mean(img < 180) > 0.002 or time.monotonic() > deadline:
            return img
        time.sleep(0.2)


def test_the_3d_viewers_play_turn_and_stay_responsive_with_8_samples(page, server, speech_clip, tiny_model):
    import time

    import numpy as np

    from cgvu import bvh
    from cgvu.outputs import gltf
    from cgvu.pipeline import load_model

    # viewer 1 is given a still figure (the same writer; every frame the rest pose), so that only a
    # drag can change its picture; the other seven play the generated motion
    sk = load_model(tiny_model).skeleton
    still = gltf.glb_bytes(bvh.Motion(sk, np.zeros((3, sk.n_channels)), 0.05))
    page.route("**/sample_1.glb", lambda route: route.fulfill(body=still, content_type="model/gltf-binary"))
    page.locator("#render input").uncheck()
    wav, text = speech_clip
    t0 = time.perf_counter()
    generate(page, wav, text, seed=4, samples=8)
    for k in range(1, 9):
        page.locator(f"#viewer-{k} canvas").wait_for()
    canvases_s = time.perf_counter() - t0
    moving = canvas_picture(page, "viewer-2")
    assert np.mean(moving < 180) > 0.002, "viewer 2 shows no figure"
    time.sleep(0.6)
    later = canvas_picture(page, "viewer-2")
    assert np.mean(np.abs(later - moving) > 20) > 0.001, "two pictures of a playing sample 0.6 s apart are the same"
    a = canvas_picture(page, "viewer-1")
    time.sleep(0.5)
    b = canvas_picture(page, "viewer-1")
    assert np.mean(np.abs(a - b) > 20) < 0.0005  # the still figure stays still ...
    box = page.locator("#viewer-1 canvas").bounding_box()
    x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
    page.mouse.move(x, y)
    page.mouse.down()
    page.mouse.move(x + 120, y, steps=6)
    page.mouse.up()
    time.sleep(0.5)
    turned = canvas_picture(page, "viewer-1")
    assert np.mean(np.abs(turned - b) > 20) > 0.002, "a drag did not turn the figure"  # ... until it is turned
    # responsive with 8 animated viewers: the page keeps drawing, its main thread is never blocked
    # for long (the longest wait of a zero-delay timer: how late a key or a click would be handled),
    # and a click opens the steering panel. Headless Chromium draws WebGL on the CPU (SwiftShader):
    # a browser with a GPU is far faster
    fps, lag_ms = page.evaluate(
        """() => new Promise(done => { let n = 0, lag = 0; const t0 = performance.now();
             function tick() { n++; if (performance.now() - t0 < 1500) requestAnimationFrame(tick); }
             function probe() { const t = performance.now();
               setTimeout(() => { lag = Math.max(lag, performance.now() - t);
                 if (performance.now() - t0 < 1500) probe(); else done([n / 1.5, lag]); }, 0); }
             requestAnimationFrame(tick); probe(); })"""
    )
    t1 = time.perf_counter()
    page.get_by_text("Steer a state").click()
    page.locator("#steer-from").wait_for(timeout=10_000)
    click_s = time.perf_counter() - t1
    assert fps >= 2 and lag_ms < 1000, (fps, lag_ms)
    page.locator("#viewers").scroll_into_view_if_needed()
    shot(page, "viewers_8_samples")
    print(
        f"8 viewers: canvases {canvases_s:.1f} s after the upload began; the page at {fps:.1f} frames/s, its longest "
        f"block {lag_ms:.0f} ms; the steering panel opened {click_s:.2f} s after the click (Playwright's waits included)"
    )


# The side-by-side video of an example clip with the shipped default model, 3 samples, seed 0:
# how different the sample views look (cgvu.eval.diagnostics.view_difference: the share of the
# figure's pixels only one of two views covers). Measured with cgvu 0.2.0's default (model 0.1.0):
# 0.208 on turn_around (0.251 big_fish, 0.187 stop_here); the paper model 0.341 (0.571, 0.416).
SHIPPED_VIEW_DIFFERENCE = 0.208
VIEW_DIFFERENCE_FLOOR = 0.9 * SHIPPED_VIEW_DIFFERENCE  # the shipped model must not fall back


@pytest.fixture(scope="module")
def default_server(tmp_path_factory):
    from cgvu import paths

    with launched_app(tmp_path_factory.mktemp("browser_default"), paths.DEFAULT_CHECKPOINT) as (url, demo):
        yield url, demo


def test_the_default_model_s_samples_look_different_side_by_side(browser, default_server, tmp_path):
    """An example clip, the shipped default model, 3 samples, seed 0, as a user asks for them: the
    side-by-side video the page plays shows three different movements, by the pixels."""
    from cgvu.eval.diagnostics import view_difference

    ctx = browser.new_context(viewport={"width": 1400, "height": 1000})
    page = ctx.new_page()
    page.set_default_timeout(180_000)
    try:
        page.goto(default_server[0])
        page.get_by_role("button", name="Generate", exact=True).wait_for()
        page.get_by_text("turn_around.wav").first.click()
        page.locator("#speech [data-testid^=waveform]").first.wait_for()
        fill_number(page, "seed", 0)
        fill_number(page, "samples", 3)
        page.get_by_role("button", name="Generate", exact=True).click()
        src = video_ready(page, "#side-by-side", timeout_ms=300_000)["src"]
        video = tmp_path / "side_by_side.mp4"
        video.write_bytes(page.request.get(src).body())
        shot(page, "default_side_by_side")
    finally:
        ctx.close()
    diff = view_difference(video, 3)
    ARTIFACTS.mkdir(exist_ok=True)
    (ARTIFACTS / "view_difference.json").write_text(json.dumps({"turn_around, 3 samples, seed 0": diff}))
    assert diff >= VIEW_DIFFERENCE_FLOOR, f"the views differ by {diff:.3f} (the shipped default: {SHIPPED_VIEW_DIFFERENCE})"
