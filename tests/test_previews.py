"""Browser-playable previews: the one preview writer (engine.episode.video.PreviewWriter)
writes H.264 yuv420p MP4s, and the HTML report's <video>s of a store made by the convert
flow play in headless Debian chromium (Playwright, as tests/test_ui.py drives it)."""

from __future__ import annotations

import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from engine.episode import PreviewWriter, read_video, write_preview

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def _probe(path: Path) -> tuple[str, str, int]:
    """(codec, pixel format, frames) of the first video stream, by PyAV."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        n = sum(1 for _ in c.decode(s))
        return s.codec_context.name, s.codec_context.pix_fmt, n


def _smooth(n: int, h: int, w: int) -> np.ndarray:
    """[n,h,w,3] uint8 gradients moving over time (compress well, like rendered frames)."""
    y, x = np.mgrid[0:h, 0:w]
    return np.stack([np.stack([(x * 4 + 3 * t) % 256, (y * 4 + t) % 256,
                               np.full_like(x, 128 + t)], -1) for t in range(n)]).astype(np.uint8)


def test_preview_writer_is_h264_yuv420p_and_reads_back(tmp_path: Path) -> None:
    frames = _smooth(12, 48, 64)
    path = write_preview(tmp_path / "p.mp4", frames, 30.0)
    assert _probe(path) == ("h264", "yuv420p", 12)
    back = read_video(path)  # OpenCV decodes it too (the evaluation's grid reads its tiles)
    assert back.shape == frames.shape
    mse = np.mean((back.astype(np.float64) - frames) ** 2)
    assert 10 * np.log10(255.0 ** 2 / mse) > 30.0  # a faithful preview, not noise
    with PreviewWriter(tmp_path / "q.mp4", 29.97, 64, 48) as vw:
        for f in frames[:3]:
            vw.write(f)
    assert vw.num_frames == 3 and _probe(tmp_path / "q.mp4")[2] == 3


def test_preview_writer_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"odd\.mp4: preview width and height must be even"):
        PreviewWriter(tmp_path / "odd.mp4", 30.0, 63, 48)
    with pytest.raises(ValueError, match=r"none\.mp4: no frames"):
        write_preview(tmp_path / "none.mp4", [], 30.0)
    with PreviewWriter(tmp_path / "w.mp4", 30.0, 64, 48) as vw:
        with pytest.raises(ValueError, match=r"frame 0: expected uint8"):
            vw.write(np.zeros((48, 64, 3), np.float32), "frame 0")
    from engine.episode import EpisodeError
    with pytest.raises(EpisodeError, match=r"no_dir/x\.mp4: cannot write the H\.264 preview"):
        write_preview(tmp_path / "no_dir" / "x.mp4", _smooth(2, 48, 64), 30.0)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium (make test installs it)")
@pytest.mark.filterwarnings("ignore::DeprecationWarning")
def test_report_videos_play_in_chromium(convert_flow_store: Path, tmp_path: Path) -> None:
    """Every <video> of the report of a converted store reaches HAVE_CURRENT_DATA (2) with
    a positive duration in chromium — which does not play mp4v (checked alongside)."""
    from playwright.sync_api import sync_playwright

    from engine.report import write_report

    store = tmp_path / "store"
    shutil.copytree(convert_flow_store, store)
    html = write_report(store).read_text("utf-8")
    srcs = re.findall(r"<video [^>]*src='file://([^']+)'", html)
    # per episode at least render's observation.mp4 and removed.mp4 (previews are off)
    assert len(srcs) >= 4 and {Path(s).name for s in srcs} >= {"observation.mp4",
                                                               "removed.mp4"}
    for s in srcs:
        assert _probe(Path(s))[:2] == ("h264", "yuv420p"), s
    # the control: the old mp4v preview, which the browser must fail on
    import cv2
    w = cv2.VideoWriter(str(tmp_path / "mp4v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0,
                        (64, 48))
    for f in _smooth(10, 48, 64):
        w.write(f)
    w.release()
    control = tmp_path / "control.html"
    control.write_text(f"<video muted preload='auto' src='{(tmp_path / 'mp4v.mp4').as_uri()}'>"
                       "</video>")
    js = ("[...document.querySelectorAll('video')].map(v => ({src: v.currentSrc, "
          "ready: v.readyState, duration: v.duration, error: v.error && v.error.code}))")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=["--no-sandbox"])
        try:
            pg = browser.new_page()
            pg.goto((store / "report.html").as_uri())
            deadline = time.monotonic() + 30
            while True:
                states = pg.evaluate(js)
                if all(v["ready"] >= 2 for v in states) or time.monotonic() > deadline:
                    break
                time.sleep(0.25)
            assert len(states) == len(srcs)
            for v in states:
                assert v["error"] is None and v["ready"] >= 2 and v["duration"] > 0, v
            pg.goto(control.as_uri())
            pg.wait_for_function("document.querySelector('video').error !== null",
                                 timeout=15_000)
            assert pg.evaluate(js)[0]["ready"] < 2
        finally:
            browser.close()
