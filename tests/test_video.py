"""Episode videos: the H.264 writer on synthetic frames, and a real `run --video 1` whose MP4s decode to frames of
the camera's size, one per policy step, with the overlay drawn and a browser able to play them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from harness.infra.video import EpisodeVideo, VideoWriter, annotate, video_name
from tests.report_runs import REAL_RUN_STEPS, chromium, real_run


def decode(path) -> list[np.ndarray]:
    """Every frame of an MP4 (RGB), through the ffmpeg the core's `imageio-ffmpeg` ships."""
    import imageio_ffmpeg

    frames = imageio_ffmpeg.read_frames(str(path))
    width, height = next(frames)["size"]
    return [np.frombuffer(raw, np.uint8).reshape(height, width, 3) for raw in frames]


def test_writer_round_trip(tmp_path):
    path = tmp_path / "v.mp4"
    w = VideoWriter(path)
    for i in range(12):
        w.add(np.full((48, 64, 3), 20 * i, dtype=np.uint8))
    assert not path.exists()  # written under a temporary name until closed
    assert w.close() == path
    frames = decode(path)
    assert len(frames) == 12 and frames[0].shape == (48, 64, 3)
    assert abs(int(frames[5].mean()) - 100) <= 3  # grey level survives the lossy encode
    with pytest.raises(ValueError, match="differs"):
        w2 = VideoWriter(tmp_path / "w.mp4")
        w2.add(np.zeros((48, 64, 3), np.uint8))
        w2.add(np.zeros((32, 64, 3), np.uint8))
    with pytest.raises(ValueError, match="even"):
        VideoWriter(tmp_path / "odd.mp4").add(np.zeros((47, 64, 3), np.uint8))
    assert VideoWriter(tmp_path / "none.mp4").close() is None


def test_annotate_draws_on_a_top_band_only():
    frame = np.full((256, 256, 3), 200, dtype=np.uint8)
    out = annotate(frame, ["step 3/30   guarded", "guard interventions: 1"])
    assert out.shape == frame.shape and (frame == 200).all()  # the input is not modified
    band = out[:40]
    assert band.min() < 100 and band.max() > 240  # darkened band with white (anti-aliased) text
    assert (out[64:] == 200).all()


def test_episode_video_failure_is_not_the_episodes(tmp_path):
    v = EpisodeVideo(tmp_path / "x.mp4", "unguarded", 10)
    v(1, {"frame": np.zeros((10, 10), np.uint8)})  # not H x W x 3: the video is dropped, nothing raises
    assert v.error and v.close() is None and not (tmp_path / "x.mp4").exists()


def test_real_video_run():
    run = real_run()
    records = [json.loads(line) for line in (run / "records.jsonl").read_text().splitlines()]
    assert {r["arm"] for r in records} == {"unguarded", "guarded"}
    for r in records:
        path = run / "videos" / video_name(r["stress_id"], r["task_id"], r["init_index"], r["arm"])
        assert path.exists(), path
        frames = decode(path)
        assert len(frames) == r["steps"] == REAL_RUN_STEPS
        assert frames[0].shape == (256, 256, 3)  # the 256x256 agentview camera
        top = frames[-1][:40]
        assert top.max() > 200 and np.median(top) < 90  # the overlay band and its text
        assert r["render"] == "every-step"  # a video episode renders every step, and its record says so
    assert not list((run / "videos").glob(".*"))  # no temporary files left


def test_browser_plays_the_video(tmp_path):
    run = real_run()
    src = (run / "videos" / "none_t0_i0_guarded.mp4").as_uri()
    page = tmp_path / "play.html"
    page.write_text(
        '<html><body><pre id="out">pending</pre><video id="v" muted></video><script>'
        'const v = document.getElementById("v"); const o = document.getElementById("out");'
        'v.onloadeddata = () => { o.textContent = "ok " + v.videoWidth + "x" + v.videoHeight; };'
        'v.onerror = () => { o.textContent = "error " + (v.error && v.error.code); };'
        f'v.src = "{src}";</script></body></html>')
    proc = chromium("--allow-file-access-from-files", "--virtual-time-budget=8000", "--dump-dom", page.as_uri())
    assert '<pre id="out">ok 256x256</pre>' in proc.stdout, proc.stdout[-2000:]
