"""The app's API through gradio_client: /generate returns the BVH files, errors come back as
readable messages, and three clients at once each get their own, correct result."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
import zipfile
from pathlib import Path

import pytest

os.environ.setdefault("CGVU_MODELS_DIR", tempfile.mkdtemp(prefix="cgvu-test-models-"))
os.environ.setdefault("CGVU_DATA_ROOT", tempfile.mkdtemp(prefix="cgvu-test-data-"))

from cgvu import bvh, paths, timeline  # noqa: E402
from cgvu.eval.load import call_generate  # noqa: E402
from cgvu.speech import audio  # noqa: E402
from tests.app_server import free_port, launched_app  # noqa: E402

EXAMPLES = sorted((paths.ASSETS / "examples").glob("*.wav"))


@pytest.fixture(scope="module")
def url(tmp_path_factory, tiny_model):
    base = tmp_path_factory.mktemp("client")
    os.environ["CGVU_TEST_CLIENT_MODELS"] = str(base / "models")
    with launched_app(base, tiny_model) as (address, _):
        yield address


def client(url):
    from gradio_client import Client

    return Client(url, verbose=False, download_files=tempfile.mkdtemp(prefix="cgvu-client-"))


def test_the_api_lists_every_endpoint_with_its_arguments(url):
    api = client(url).view_api(return_format="dict", print_info=False)["named_endpoints"]
    assert {"/generate", "/steer", "/new_seed", "/start_training", "/stop_training"} <= set(api)
    params = [p["parameter_name"] for p in api["/generate"]["parameters"]]
    assert params == [
        "audio",
        "text",
        "transcript",
        "model",
        "seed",
        "samples",
        "temperature",
        "render",
        "bvh_fps",
        "target_skeleton",
        "joint_map",
    ]
    assert api["/generate"]["returns"][0]["component"] == "File"
    assert [p["parameter_name"] for p in api["/steer"]["parameters"]][-4:] == ["module", "state", "start_s", "end_s"]


def test_generate_returns_the_bvh_files(url, speech_clip):
    wav, text = speech_clip
    out = call_generate(client(url), wav, text, seed=2, samples=2, render=True)
    bvhs, zip_path, summary = out[0], out[1], out[2]
    assert [Path(p).name for p in bvhs] == ["sample_1.bvh", "sample_2.bvh"]
    n = timeline.n_frames(len(audio.load(wav)), audio.SAMPLE_RATE)
    assert all(bvh.read(p).n_frames == n for p in bvhs)
    assert summary["seed"] == 2 and summary["n_frames"] == n and summary["words_source"] == "aligned"
    assert Path(out[8]).suffix == ".mp4" and Path(out[16]).suffix == ".png"  # sample 1's video and heatmap
    glbs, viewers = out[-9], out[-8:]  # the GLB files, then the 8 3D viewers (shown; their files came first)
    assert [Path(p).name for p in glbs] == ["sample_1.glb", "sample_2.glb"] and summary["glb"] == ["sample_1.glb", "sample_2.glb"]
    assert [Path(p).read_bytes()[:4] for p in glbs] == [b"glTF"] * 2
    assert [v["visible"] for v in viewers] == [True, True] + ["hidden"] * 6
    with zipfile.ZipFile(zip_path) as z:
        assert {"sample_1.bvh", "sample_1.glb", "sample_1.mp4", "side_by_side.mp4", "result.json"} <= set(z.namelist())


def test_generate_writes_bvh_at_the_asked_frame_rate(url, speech_clip):

    wav, text = speech_clip
    out = call_generate(client(url), wav, text, bvh_fps=30)
    m = bvh.read(out[0][0])
    n = timeline.n_frames(len(audio.load(wav)), audio.SAMPLE_RATE)
    assert m.fps == pytest.approx(30, rel=1e-4) and m.n_frames == round(n * 1.5)
    assert out[2]["bvh_fps"] == 30 and out[2]["n_frames"] == n


def test_generate_writes_on_an_uploaded_rig(url, speech_clip, tmp_path):

    from cgvu import paths

    rig = paths.genea_format_dir() / "bvhFile.bvh"
    if not rig.is_file():
        pytest.skip(f"{rig} not found")
    wav, text = speech_clip
    out = call_generate(client(url), wav, text, bvh_fps=30, target_skeleton=rig, joint_map=None)
    m = bvh.read(out[0][0])
    assert m.skeleton.same_as(bvh.read(rig).skeleton) and m.fps == pytest.approx(30, rel=1e-4)
    assert out[2]["retarget"]["convention"] == "standard" and "Rig:" in out[4]
    (tmp_path / "map.json").write_text('{"l_hand": "NoSuchJoint"}')
    with pytest.raises(Exception, match="no joint 'NoSuchJoint'"):
        call_generate(client(url), wav, text, bvh_fps=20, target_skeleton=rig, joint_map=tmp_path / "map.json")


def test_api_errors_are_readable_and_the_app_stays_usable(url, speech_clip):

    c = client(url)
    with pytest.raises(Exception, match="no speech given"):
        call_generate(c, None, "hello", 0, 1)
    with pytest.raises(Exception, match="French"):
        call_generate(c, speech_clip[0], "je suis très content de vous voir", 0, 1)
    with pytest.raises(Exception, match="unknown model"):
        call_generate(c, speech_clip[0], "", 0, 1, model="/etc/passwd")
    assert call_generate(c, *speech_clip, 0, 1)[0]


def test_a_model_trained_after_launch_is_usable_through_the_api(url, speech_clip, tiny_model):

    run = Path(os.environ["CGVU_TEST_CLIENT_MODELS"]) / "late-run"
    run.mkdir(parents=True)
    shutil.copyfile(tiny_model, run / "model.pt")
    out = call_generate(client(url), *speech_clip, 0, 1, model="late-run")
    assert out[2]["checkpoint"] == str(run / "model.pt")


def test_steer_and_new_seed_endpoints(url, speech_clip):
    from gradio_client import handle_file

    c = client(url)
    seed = c.predict(api_name="/new_seed")
    assert isinstance(seed, (int, float)) and 0 <= seed < 2**31
    video, h0, h1, forced, note = c.predict(
        audio=handle_file(str(speech_clip[0])),
        text=speech_clip[1],
        transcript=None,
        model="default model",
        seed=1,
        temperature=0.5,
        module="1",
        state="2",
        start_s=1.0,
        end_s=2.0,
        api_name="/steer",
    )
    assert Path(video["video"] if isinstance(video, dict) else video).suffix == ".mp4"
    assert bvh.read(forced).n_frames > 0 and "Forced module 1 to state 2" in note


def test_three_clients_at_once_each_get_their_own_result(url):
    assert len(EXAMPLES) >= 3, "run scripts/make_examples.py"
    jobs = [(EXAMPLES[i], (EXAMPLES[i].with_suffix(".txt")).read_text().strip(), 100 + i) for i in range(3)]
    results, errors = {}, []

    def run(wav, text, seed):
        try:
            results[seed] = call_generate(client(url), wav, text, seed, samples=2)
        except Exception as e:  # noqa: BLE001 - reported by the main thread
            errors.append(e)

    threads = [threading.Thread(target=run, args=j) for j in jobs]
    for t in threads:
        t.start()
    for t in threads:
        t.join(600)
    assert not errors, errors
    contents = set()
    for wav, text, seed in jobs:
        bvhs, zip_path, summary = results[seed][:3]
        n = timeline.n_frames(len(audio.load(wav)), audio.SAMPLE_RATE)
        assert summary["seed"] == seed and summary["n_frames"] == n
        assert [w["word"] for w in summary["words"]][:3] == text.replace(",", "").split()[:3]
        for p in bvhs:
            assert bvh.read(p).n_frames == n
            contents.add(Path(p).read_bytes())
        with zipfile.ZipFile(zip_path) as z:
            inside = json.loads(z.read("result.json"))
        assert inside["seed"] == seed and inside["n_frames"] == n
    assert len({timeline.n_frames(len(audio.load(w)), audio.SAMPLE_RATE) for w, _, _ in jobs}) == 3  # the clips differ in length
    assert len(contents) == 6  # 3 requests x 2 samples, all different files


def test_only_the_apps_own_files_are_served(url, tmp_path, speech_clip):
    import urllib.error
    import urllib.parse
    import urllib.request

    from gradio_client import Client

    secret = Path(os.environ["CGVU_TEST_CLIENT_MODELS"]).parent / "data" / "secret.txt"
    secret.parent.mkdir(parents=True, exist_ok=True)
    secret.write_text("not for download")
    secret_glb = secret.with_name("secret.glb")  # a GLB the app did not write, where the viewer would look
    secret_glb.write_bytes(b"glTF not for download")

    # the 3D viewer's file, as the page's first answer gives it (later answers leave the viewer be)
    class Streaming:  # call_generate's arguments, submitted: every answer stays readable
        def __init__(self, client):
            self.client = client

        def predict(self, **kw):
            return self.client.submit(**kw)

    job = call_generate(Streaming(Client(url, verbose=False, download_files=False)), *speech_clip, 0, 1)
    job.result()
    viewer = job.outputs()[0][-8]["value"]  # the 8 viewers come last; sample 1's
    served = viewer["path"]
    assert Path(served).name == "sample_1.glb" and urllib.request.urlopen(viewer["url"]).read(4) == b"glTF"
    sneaky = [
        f"{served}/../../../{secret_glb.name}",
        f"{Path(served).parent}/../{Path(served).parent.name}/../../{secret_glb.name}",
        urllib.parse.quote(f"{Path(served).parent}/../../secret.glb"),
        str(secret_glb),
        str(secret_glb.parent / ".." / "data" / "secret.glb"),
        f"{Path(served).parent}/%2e%2e/%2e%2e/etc/passwd",
    ]
    for path in ("/etc/passwd", str(secret), str(paths.ASSETS / "default_model.pt"), str(Path(__file__)), *sneaky):
        with pytest.raises(urllib.error.HTTPError) as e:
            urllib.request.urlopen(f"{url}gradio_api/file={path}")
        assert e.value.code in (403, 404), path


def test_uploads_over_the_limit_are_refused(tmp_path, tiny_model):
    import urllib.error
    import urllib.request

    import app as app_module
    from cgvu.app.settings import AppSettings

    settings = AppSettings.from_env(
        checkpoint=tiny_model, models_dir=tmp_path / "m", data_root=tmp_path / "d", work_dir=tmp_path / "w", max_upload_mb=1
    )
    demo = app_module.build_app(settings)
    port = free_port()
    demo.launch(prevent_thread_lock=True, quiet=True, **{**app_module.launch_options(settings), "server_port": port})
    try:

        def upload(n_bytes):
            boundary = "cgvuboundary"
            body = (
                (
                    f'--{boundary}\r\nContent-Disposition: form-data; name="files"; filename="a.wav"\r\n'
                    f"Content-Type: audio/wav\r\n\r\n"
                ).encode()
                + b"\0" * n_bytes
                + f"\r\n--{boundary}--\r\n".encode()
            )
            req = urllib.request.Request(
                f"http://127.0.0.1:{port}/gradio_api/upload",
                data=body,
                method="POST",
                headers={"Content-Type": f"multipart/form-data; boundary={boundary}"},
            )
            return urllib.request.urlopen(req)

        assert upload(1000).status == 200
        with pytest.raises(urllib.error.HTTPError) as e:
            upload(2 << 20)
        assert e.value.code == 413
    finally:
        demo.close()
