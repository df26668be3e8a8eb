"""Animations of runs (cmpc.report.animation, cmpc run/reproduce --animate) and their place in report.html.

Fast tests draw a 3 s run of the iced turn; the slow ones animate the whole iced turn through
the CLI (GIF, and MP4 when ffmpeg is installed) and open its report in headless Chromium
(tests/browser.py).
"""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import replace
from pathlib import Path

import browser
import numpy as np
import pytest
from PIL import Image

from cmpc.cli import main
from cmpc.config.controller import Horizon
from cmpc.report import animation as anim
from cmpc.report.html import write_report
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate


@pytest.fixture(scope="module")
def short_scenario():
    """The iced reference turn cut to 3 s with a 13-stage horizon: a run takes about a second."""
    sc = reference_turn(ice=True)
    return replace(sc, sim=replace(sc.sim, t_max=3.0, plan_every=5),
                   controller=replace(sc.controller, horizon=Horizon.two_rate(n_short=3, n_long=10)))


@pytest.fixture(scope="module")
def short_run(short_scenario):
    return simulate(short_scenario, "cmpc")


def gif_frames(path: Path, every: int = 1) -> list[np.ndarray]:
    """Every ``every``-th frame of a GIF (the first and the last included) as RGB arrays."""
    frames = []
    with Image.open(path) as im:
        n = im.n_frames
        for k in sorted(set(range(0, n, every)) | {n - 1}):
            im.seek(k)
            frames.append(np.asarray(im.convert("RGB")).copy())
    return frames


def gif_frame_count(path: Path) -> int:
    with Image.open(path) as im:
        return im.n_frames


def dark_pixels_moved(a: np.ndarray, b: np.ndarray) -> float:
    """How far [px] the dark pixels (the car's body) moved in the overview from frame a to frame b.

    Only the left half below the label strip and above the legend counts (the overview). Dark
    pixels present in both frames (tick labels, titles) cancel; what is left is where the car was
    and where it is.
    """
    h, w, _ = a.shape
    rows, cols = slice(int(0.1 * h), int(0.85 * h)), slice(0, w // 2)
    luma = lambda f: (f[rows, cols] @ np.array([0.299, 0.587, 0.114]))  # noqa: E731
    da, db = luma(a) < 60, luma(b) < 60
    gone, came = np.argwhere(da & ~db), np.argwhere(db & ~da)
    if len(gone) == 0 or len(came) == 0:
        return 0.0
    return float(np.linalg.norm(gone.mean(axis=0) - came.mean(axis=0)))


def is_drawn(frame: np.ndarray) -> bool:
    """Not blank: many colours, and far from a single flat colour."""
    packed = frame.reshape(-1, 3).astype(np.uint32) @ np.array([1 << 16, 1 << 8, 1], dtype=np.uint32)
    return np.unique(packed).size > 20 and float(frame.std()) > 20.0


# ------------------------------------------------------------------------------- frame times
def test_frame_times_real_time_at_20_fps(short_run):
    t = anim.frame_times(short_run)
    assert t[0] == short_run.t[0] and t[-1] == pytest.approx(short_run.t[-1])
    assert np.allclose(np.diff(t)[:-1], 0.05)
    assert t.size == pytest.approx((short_run.t[-1] - short_run.t[0]) / 0.05 + 1, abs=1)


def test_frame_times_playback_speed_strides_the_run(short_run):
    slow, fast = anim.frame_times(short_run, 20, 1.0), anim.frame_times(short_run, 20, 4.0)
    assert np.allclose(np.diff(fast)[:-1], 0.2)
    assert fast.size == pytest.approx(slow.size / 4, abs=1)


@pytest.mark.parametrize("fps, speed, match", [(0, 1, "fps"), (60, 1, "fps"), (float("nan"), 1, "fps"),
                                               (20, 0, "playback_speed"), (20, -1, "playback_speed")])
def test_frame_times_rejects_bad_rates(short_run, fps, speed, match):
    with pytest.raises(ValueError, match=match):
        anim.frame_times(short_run, fps, speed)


# ------------------------------------------------------------------------------- obstacles
def test_box_obstacle_static_and_moving():
    box = anim.BoxObstacle(length=4.0, width=2.0, x=[10.0], y=[1.0], psi=[0.0])
    corners = box.outline_at(5.0)[:4]
    assert np.allclose(np.sort(corners[:, 0]), [8, 8, 12, 12]) and np.allclose(np.sort(corners[:, 1]), [0, 0, 2, 2])
    moving = anim.BoxObstacle(4.0, 2.0, x=[0.0, 10.0], y=[0.0, 0.0], psi=[0.0, 0.0], t=[0.0, 2.0])
    assert np.allclose(moving.outline_at(1.0)[:4].mean(axis=0), [5.0, 0.0])
    assert np.allclose(moving.outline_at(9.0)[:4].mean(axis=0), [10.0, 0.0])  # held after the last pose


@pytest.mark.parametrize("kwargs, match", [
    ({"length": 0.0, "width": 1.0, "x": [0], "y": [0], "psi": [0]}, "length"),
    ({"length": 1.0, "width": 1.0, "x": [0, 1], "y": [0], "psi": [0, 0], "t": [0, 1]}, "y"),
    ({"length": 1.0, "width": 1.0, "x": [0, 1], "y": [0, 0], "psi": [0, 0]}, "increasing times"),
    ({"length": 1.0, "width": 1.0, "x": [0, 1], "y": [0, 0], "psi": [0, 0], "t": [1, 1]}, "increasing times"),
    ({"length": 1.0, "width": 1.0, "x": [np.nan], "y": [0], "psi": [0]}, "finite"),
])
def test_box_obstacle_rejects_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        anim.BoxObstacle(**kwargs)


# ------------------------------------------------------------------------------- animate_run
def test_gif_of_a_short_run(short_run, short_scenario, tmp_path):
    info = anim.animate_run(short_run, short_scenario, tmp_path / "short", formats=["gif"])
    assert set(info.files) == {"gif"} and info.files["gif"] == tmp_path / "short.gif"
    frames = gif_frames(info.files["gif"])
    assert len(frames) == info.frames == anim.frame_times(short_run).size
    assert frames[0].shape == (info.size[1], info.size[0], 3)
    assert all(is_drawn(f) for f in (frames[0], frames[len(frames) // 2], frames[-1]))
    # 3 s at 5 m/s is 15 m: on the overview (about 76 m across 390 px) some 75 px.
    assert dark_pixels_moved(frames[0], frames[-1]) > 40
    assert dark_pixels_moved(frames[0], frames[1]) < dark_pixels_moved(frames[0], frames[-1])
    with Image.open(info.files["gif"]) as im:
        assert im.info["duration"] == 50 and im.info["loop"] == 0  # 20 frames/s, forever
    assert info.frames_per_s > 0 and info.frame_dt == pytest.approx(0.05)


def test_obstacles_are_drawn(short_run, short_scenario, tmp_path):
    box = anim.BoxObstacle(length=4.5, width=1.9, x=[25.0], y=[-1.5], psi=[0.0])
    plain = anim.animate_run(short_run, short_scenario, tmp_path / "plain", formats=["gif"], playback_speed=3.0)
    boxed = anim.animate_run(short_run, short_scenario, tmp_path / "boxed", formats=["gif"], playback_speed=3.0,
                             obstacles=[box])
    a, b = gif_frames(plain.files["gif"])[0], gif_frames(boxed.files["gif"])[0]
    purple = np.array([0x7F, 0x3F, 0x98])  # the obstacle colour, blended on white at alpha 0.7
    near = lambda f: int((np.abs(f.astype(int) - (0.7 * purple + 0.3 * 255)).sum(axis=2) < 40).sum())  # noqa: E731
    # A few anti-aliased pixels of other colours may fall near the obstacle's (12 with matplotlib
    # 3.8.4 and Pillow 10.4); the box adds its own area on top of them.
    assert near(b) - near(a) > 50, (near(b), near(a))


def test_animate_run_rejects_bad_input(short_run, short_scenario, tmp_path):
    with pytest.raises(ValueError, match="formats"):
        anim.animate_run(short_run, short_scenario, tmp_path / "x", formats=["avi"])
    with pytest.raises(ValueError, match="Scenario"):
        anim.animate_run(short_run, None, tmp_path / "x")
    with pytest.raises(ValueError, match="outline_at"):
        anim.animate_run(short_run, short_scenario, tmp_path / "x", obstacles=[(1, 2)])
    with pytest.raises(anim.AnimationError, match="does not exist"):
        anim.animate_run(short_run, short_scenario, tmp_path / "missing" / "x", formats=["gif"])


def test_mp4_without_ffmpeg_is_a_clear_error(short_run, short_scenario, tmp_path, monkeypatch):
    monkeypatch.setattr(anim, "ffmpeg_path", lambda: None)
    with pytest.raises(anim.AnimationError, match="ffmpeg"):
        anim.animate_run(short_run, short_scenario, tmp_path / "x", formats=["mp4"])
    info = anim.animate_run(short_run, short_scenario, tmp_path / "x", playback_speed=3.0)  # default: GIF only
    assert set(info.files) == {"gif"}


def ffprobe_frames(path: Path) -> int:
    out = subprocess.run(["ffprobe", "-v", "error", "-count_frames", "-select_streams", "v:0", "-show_entries",
                          "stream=nb_read_frames,width,height,codec_name", "-of", "json", str(path)],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)["streams"][0]


@pytest.mark.skipif(shutil.which("ffmpeg") is None or shutil.which("ffprobe") is None,
                    reason="ffmpeg/ffprobe not installed (Debian: apt-get install ffmpeg)")
def test_mp4_of_a_short_run(short_run, short_scenario, tmp_path):
    info = anim.animate_run(short_run, short_scenario, tmp_path / "short.mp4")
    assert set(info.files) == {"gif", "mp4"}
    stream = ffprobe_frames(info.files["mp4"])
    assert int(stream["nb_read_frames"]) == info.frames == len(gif_frames(info.files["gif"]))
    assert (stream["codec_name"], stream["width"], stream["height"]) == ("h264", *info.size)
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind


# ------------------------------------------------------------------------------- report.html
def test_report_refers_to_animations_by_relative_path(short_run, short_scenario, tmp_path):
    (tmp_path / "animations").mkdir()
    info = anim.animate_run(short_run, short_scenario, tmp_path / "animations" / "run", formats=["gif"],
                            playback_speed=3.0)
    metrics = {"runs": {"ice_turn/cmpc": short_run.metrics}}
    page = write_report(tmp_path, metrics, {}, "t",
                        animations={"ice_turn/cmpc": {"gif": info.files["gif"], "caption": "a <caption>"}})
    text = page.read_text()
    assert 'src="animations/run.gif"' in text and str(tmp_path) not in text
    assert "<progress>" in text and 'class="loading"' in text and "a &lt;caption&gt;" in text


def test_report_rejects_bad_animations(short_run, tmp_path, tmp_path_factory):
    metrics = {"runs": {"r": short_run.metrics}}
    (tmp_path / "fake.gif").write_bytes(b"not a gif at all")
    (tmp_path / "fake.mp4").write_bytes(b"GIF89a and more bytes")
    outside = tmp_path_factory.mktemp("elsewhere") / "a.gif"
    outside.write_bytes(b"GIF89a" + bytes(20))
    for spec, match in [({"gif": "missing.gif"}, "not found"), ({"gif": "fake.gif"}, "not a GIF"),
                        ({"mp4": "fake.mp4"}, "not an MP4"), ({"caption": "c"}, "names no file"),
                        ({"gif": "fake.gif", "webm": "x"}, "unknown key"), ({"gif": outside}, "not inside")]:
        with pytest.raises(ValueError, match=match):
            write_report(tmp_path, metrics, {}, "t", animations={"r": spec})


# ------------------------------------------------------------------------------- CLI
@pytest.mark.parametrize("argv, match", [
    (["run", "ice_turn", "--fps", "10"], "--fps sets the animation; add --animate"),
    (["run", "ice_turn", "--animate", "--fps", "0"], "--fps must be in"),
    (["run", "ice_turn", "--animate", "--fps", "80"], "--fps must be in"),
    (["reproduce", "--playback-speed", "2"], "--playback-speed sets the animation"),
    (["reproduce", "--animate", "--playback-speed", "-1"], "--playback-speed must be a finite number > 0"),
    (["run", "ice_turn", "--animate", "--playback-speed", "inf"], "--playback-speed must be a finite number > 0"),
    (["run", "ice_turn", "--animate", "--fps", "0.01"], "--fps must be in [0.1, 50]"),
    (["run", "ice_turn", "--animate", "--playback-speed", "1e-6"], "frames, more than 20000"),
    (["reproduce", "--animate", "--playback-speed", "1e-6"], "frames, more than 20000"),
])
def test_cli_rejects_bad_animation_flags(argv, match, tmp_path, capsys):
    assert main(argv + ["--out", str(tmp_path / "out")]) == 2
    assert match in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


# ------------------------------------------------------------------------------- slow: the iced turn
@pytest.fixture(scope="module")
def iced_turn_run(tmp_path_factory):
    """``cmpc run ice_turn --animate`` (the whole turn, CMPC), its output folder."""
    out = tmp_path_factory.mktemp("ice_run") / "out"
    assert main(["run", "ice_turn", "--out", str(out), "--animate"]) == 0
    return out


@pytest.mark.slow
def test_iced_turn_animation_has_frames_and_the_car_moves(iced_turn_run):
    gif = iced_turn_run / "animations" / "ice_turn_cmpc.gif"
    n = gif_frame_count(gif)
    t = np.loadtxt(iced_turn_run / "timeseries.csv", delimiter=",", skiprows=1, usecols=0)
    assert n >= 20
    # Real time at 20 frames/s: a frame every 0.05 s of the run, the last sample included.
    assert n == int(np.ceil((t[-1] - t[0]) / 0.05 - 1e-6)) + 1
    frames = gif_frames(gif, every=n // 8)
    assert all(is_drawn(f) for f in frames)
    moved = [dark_pixels_moved(a, b) for a, b in zip(frames, frames[1:])]
    assert min(moved[:-1]) > 20  # the car moves between the sampled frames (about 3 s apart)


@pytest.mark.slow
@pytest.mark.skipif(shutil.which("ffprobe") is None, reason="ffmpeg/ffprobe not installed (Debian: apt-get install ffmpeg)")
def test_iced_turn_mp4_matches_the_gif(iced_turn_run):
    mp4 = iced_turn_run / "animations" / "ice_turn_cmpc.mp4"
    n = gif_frame_count(iced_turn_run / "animations" / "ice_turn_cmpc.gif")
    assert int(ffprobe_frames(mp4)["nb_read_frames"]) == n >= 20


@pytest.mark.slow
def test_iced_turn_report_embeds_the_animation(iced_turn_run):
    text = (iced_turn_run / "report.html").read_text()
    main_file = "animations/ice_turn_cmpc.mp4" if shutil.which("ffmpeg") else "animations/ice_turn_cmpc.gif"
    assert f'src="{main_file}"' in text
    assert 'href="animations/ice_turn_cmpc.gif"' in text
    assert str(iced_turn_run) not in text and ".partial" not in text


# ------------------------------------------------------------------------------- slow: in a browser
needs_browser = pytest.mark.skipif(browser.skip_reason() is not None, reason=str(browser.skip_reason()))


def settled_state(page) -> dict:
    return page.js("""
        const box = document.querySelector('.anim'), media = box.querySelector('img, video');
        return {state: box.dataset.state, bars: document.querySelectorAll('.anim .loading').length,
                tag: media.tagName, width: media.videoWidth || media.naturalWidth || 0,
                ready: media.tagName === 'VIDEO' ? media.readyState : (media.complete ? 4 : 0),
                error: media.error ? String(media.error.message || media.error.code) : null,
                text: box.innerText};""")


@pytest.mark.slow
@needs_browser
def test_report_in_chromium_shows_tables_figures_and_animation(iced_turn_run, tmp_path):
    moved = tmp_path / "moved elsewhere"  # relative paths: the folder works wherever it lies
    shutil.copytree(iced_turn_run, moved)
    with browser.open_page(moved / "report.html") as page:
        assert page.js("return document.title") == "cmpc run: ice_turn/cmpc"
        assert page.js("return document.querySelector('h1').textContent") == "cmpc run: ice_turn/cmpc"
        assert "ice_turn/cmpc" in page.js("return document.querySelector('table.metrics').innerText")
        anim_state = settled_state(page)
        assert anim_state["state"] == "loaded" and anim_state["bars"] == 0 and anim_state["error"] is None
        assert anim_state["width"] == 960 and anim_state["ready"] >= 2
        assert anim_state["tag"] == ("VIDEO" if shutil.which("ffmpeg") else "IMG")
        figures = page.driver.find_elements("css selector", "figure img")
        assert len(figures) >= 3
        assert all(page.js("return arguments[0].complete && arguments[0].naturalWidth > 0", f) for f in figures)
        whole = page.screenshot()  # one capture of the whole page, cut into the elements' boxes
        assert whole.shape[0] > 2000 and not browser.is_blank(whole)
        boxes = [page.box(f) for f in figures]
        boxes.append(page.box(page.driver.find_element("css selector", ".anim img, .anim video")))
        boxes.append(page.box(page.driver.find_element("css selector", "table.metrics")))
        assert all(w > 100 and h > 30 for _, _, w, h in boxes)
        assert not [b for b in boxes if browser.is_blank(browser.crop(whole, b))]
        errors = [e for e in page.console() if e["level"] in ("SEVERE", "WARNING")]
        assert errors == []


@pytest.mark.slow
@needs_browser
def test_report_in_chromium_says_when_an_animation_is_missing(iced_turn_run, tmp_path):
    broken = tmp_path / "broken"
    shutil.copytree(iced_turn_run, broken)
    shutil.rmtree(broken / "animations")
    with browser.open_page(broken / "report.html") as page:
        state = settled_state(page)
        assert state["state"] == "failed" and state["bars"] == 1
        assert "could not load animations/ice_turn_cmpc" in state["text"]
        # The console check of the test above can fail: the missing file is a console error.
        assert any(e["level"] == "SEVERE" and "ice_turn_cmpc" in e["message"] for e in page.console())


@pytest.mark.slow
@needs_browser
def test_gif_only_report_in_chromium(short_run, short_scenario, tmp_path):
    (tmp_path / "animations").mkdir()
    info = anim.animate_run(short_run, short_scenario, tmp_path / "animations" / "short", formats=["gif"])
    write_report(tmp_path, {"runs": {"ice_turn/cmpc": short_run.metrics}}, {}, "GIF only",
                 animations={"ice_turn/cmpc": {"gif": info.files["gif"]}})
    with browser.open_page(tmp_path / "report.html") as page:
        state = settled_state(page)
        assert (state["state"], state["tag"], state["width"], state["bars"]) == ("loaded", "IMG", info.size[0], 0)
        assert not browser.is_blank(page.screenshot(page.driver.find_element("css selector", ".anim img")))
        assert [e for e in page.console() if e["level"] in ("SEVERE", "WARNING")] == []
