"""Animations (omnirobot.figures.animation, omnirobot animate; docs/animation.md): the
frame rule, the frames themselves, the decoded MP4 and GIF against the run's poses, the
provenance, and the command's errors."""

from __future__ import annotations

import hashlib
import json
import math
import re
import subprocess
from pathlib import Path

import numpy as np
import pytest
from matplotlib import colormaps
from matplotlib.backends.backend_agg import FigureCanvasAgg
from PIL import Image
from typer.testing import CliRunner

from omnirobot._version import __version__
from omnirobot.cli.app import app
from omnirobot.experiments.config import run_config, validate_config
from omnirobot.figures import animation as an
from omnirobot.io import RunFiles, write_run

MAGENTA = "#ff00ff"  # the body-centre dot in the pixel tests: no other artist has it
#: the largest distance (px, per axis) of the dot's centroid from the mapped pose in a
#: rendered frame: the dot (a disk of radius 3 px at its exact position) is cut to the
#: whole pixels over the threshold of _centre_of, which moves the centroid by up to
#: 0.26 px (measured over 60 frames at three frame sizes); 0.35 px
DOT_TOL = 0.35
SMALL = (320, 300)  # px: small frames keep the encoding cheap
FPS = 10.0


def _run(**tables):
    data = {"simulation": {"duration": 1.0}, **tables}
    return run_config(validate_config(data))


@pytest.fixture(scope="module")
def omni3():
    return _run(controller={"type": "smc"})


@pytest.fixture(scope="module")
def mecanum():
    return _run(robot={"platform": "mecanum4"}, plant={"u_max": 24.0})


@pytest.fixture(scope="module")
def folders(tmp_path_factory, omni3, mecanum):
    root = tmp_path_factory.mktemp("anim")
    write_run(omni3, root / "omni3")
    write_run(mecanum, root / "mecanum")
    return root


def _centre_of(rgb: np.ndarray) -> np.ndarray:
    """(column, row) of the centroid of the magenta pixels, in pixel-centre coordinates."""
    r, g, b = (rgb[..., i].astype(int) for i in range(3))
    mask = (r > 190) & (b > 190) & (g < 90)
    assert 8 <= mask.sum() <= 200, mask.sum()  # one dot of about 7 px across
    rows, cols = np.nonzero(mask)
    return np.array([cols.mean() + 0.5, rows.mean() + 0.5])


# ---------------------------------------------------------------------------
# the frame rule (docs/animation.md §2)
# ---------------------------------------------------------------------------


def test_frame_count_rule():
    assert an.frame_count(10.0, 25.0) == 251  # the paper's 10 s, real time
    assert an.frame_count(1.0, 10.0, 2.0) == 6  # frames at 0, 0.2, ..., 1.0 s
    assert an.frame_count(0.95, 10.0) == 10  # the last frame, 0.9 s, before the end
    # 0.58 * 50 is 28.999999999999996 in floating point: still 29 frame periods
    assert an.frame_count(0.58, 50.0) == 30
    times = an.frame_times(0.0, 1.0, 10.0, 0.5)
    np.testing.assert_array_equal(times, np.arange(21) * 0.05)


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"fps": 0.5}, "fps: must be in [1, 60]"),
        ({"fps": 1e6}, "fps: must be in [1, 60]"),
        ({"fps": math.nan}, "fps: must be in [1, 60]"),
        ({"speed": 0.0}, "speed: must be a finite number > 0"),
        ({"speed": -1.0}, "speed: must be a finite number > 0"),
        ({"speed": 1e-6}, "more than the limit 20000"),
    ],
)
def test_frame_count_refuses(kw, message):
    args = {"fps": 25.0, "speed": 1.0, **kw}
    with pytest.raises(ValueError, match=re.escape(message)):
        an.frame_count(10.0, **args)


def test_absurd_lengths_are_refused_before_drawing():
    # a 1e5 s run: 2.5 million frames at 25 fps; refused from the count alone
    with pytest.raises(ValueError, match="more than the limit"):
        an.frame_count(1e5, 25.0)


def test_nearest_sample():
    t = np.arange(5) * 0.1  # 0, 0.1, ..., 0.4
    idx = an.sample_indices(t, np.array([0.0, 0.04, 0.05, 0.06, 0.39, 0.4, 7.0]))
    # ties (0.05) go to the earlier sample; beyond the end: the last sample
    assert idx.tolist() == [0, 0, 0, 1, 4, 4, 4]


# ---------------------------------------------------------------------------
# the frames
# ---------------------------------------------------------------------------


def test_frames_size_and_motion(omni3):
    anim = an.animate(omni3, fps=FPS, size=SMALL)
    assert anim.n_frames == 11  # floor(1 s * 10 / 1) + 1
    assert anim.indices[0].tolist() == [100 * j for j in range(11)]  # dt = 1 ms
    first, last = anim.frame_rgb(0), anim.frame_rgb(10)
    assert first.shape == (SMALL[1], SMALL[0], 3) and first.dtype == np.uint8
    assert np.count_nonzero(np.any(first != last, axis=2)) > 500  # the robot moved
    # blitting draws the same picture as a full draw of the figure, to the bit
    frame = anim.frame_rgb(6)
    anim._update(6)
    canvas = FigureCanvasAgg(anim.figure)
    canvas.draw()
    np.testing.assert_array_equal(np.asarray(canvas.buffer_rgba())[..., :3], frame)


def test_body_centre_pixel_in_frames(omni3):
    anim = an.animate(omni3, fps=FPS, size=SMALL, centre_color=MAGENTA)
    for j in (0, 4, 10):
        k = anim.indices[0, j]
        want = anim.world_to_pixel(omni3.q[k, :2])
        np.testing.assert_allclose(_centre_of(anim.frame_rgb(j)), want, atol=DOT_TOL)


def test_both_engines_give_the_same_frames():
    import omnirobot as o

    ref = o.make_reference("circle")
    # the kernel of the omni3 fixture's triple: nothing new to compile
    runs = [
        o.simulate(o.OmniRobot(), o.SlidingModeController(), ref, duration=0.3, engine=engine)
        for engine in ("python", "compiled")
    ]
    frames = [list(an.animate(r, fps=10.0, size=SMALL).iter_rgb()) for r in runs]
    assert len(frames[0]) == 4
    for a, b in zip(*frames, strict=True):
        np.testing.assert_array_equal(a, b)


def test_wheel_colours_are_the_voltages(mecanum):
    anim = an.animate(mecanum, fps=FPS, size=SMALL)
    assert anim.scale_kind == "limit" and anim.color_scale == 24.0
    wheels = anim._moving[[type(a).__name__ for a in anim._moving].index("PolyCollection")]
    anim._update(3)
    k = anim.indices[0, 3]
    assert len(wheels.get_paths()) == 4  # four wheels, from the wheel table
    cmap = colormaps[an.COLORMAP]
    want = cmap((mecanum.u[k] + 24.0) / 48.0)
    FigureCanvasAgg(anim.figure).draw()  # the colours are mapped when drawn
    np.testing.assert_allclose(wheels.get_facecolor(), want, atol=1e-12)


def test_side_by_side(omni3, mecanum):
    anim = an.animate({"A": omni3, "B": mecanum}, fps=FPS, layout="side",
                      centre_color=MAGENTA)  # fmt: skip
    assert anim.size == (2 * 420 + 18 + 62 + 96, 420 + 70 + 34)
    rgb = anim.frame_rgb(5)
    split = int(anim.figure.axes[0].bbox.x1) + 9  # between the panels
    for i, (part, offset) in enumerate(((rgb[:, :split], 0), (rgb[:, split:], split))):
        k = anim.indices[i, 5]
        want = anim.world_to_pixel(anim.runs[i].q[k, :2], run=i)
        got = _centre_of(part) + (offset, 0)
        np.testing.assert_allclose(got, want, atol=DOT_TOL)


# ---------------------------------------------------------------------------
# the files: MP4 and GIF decoded
# ---------------------------------------------------------------------------


def test_mp4_decoded_frame_shows_the_robot_where_the_run_was(omni3, tmp_path):
    # the only test that needs the ffmpeg binary (the test extra installs it)
    imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")
    anim = an.animate(omni3, fps=FPS, size=SMALL, centre_color=MAGENTA)
    out = tmp_path / "run.mp4"
    files = an.save_animation(anim, out)
    assert files == [out, tmp_path / "run.mp4.json"]
    reader = imageio_ffmpeg.read_frames(str(out))
    meta = next(reader)
    assert tuple(meta["size"]) == SMALL and meta["fps"] == FPS
    frames = [np.frombuffer(b, np.uint8).reshape(SMALL[1], SMALL[0], 3) for b in reader]
    assert len(frames) == anim.n_frames
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).max() > 100
    j = 7  # t = 0.7 s
    want = anim.world_to_pixel(omni3.q[anim.indices[0, j], :2])
    # H.264 in yuv420p stores the colour at half resolution (2x2 blocks) and the
    # encoder's quantisation blurs the dot's rim, so the magenta core moves more than in
    # the rendered frame (DOT_TOL): measured up to 0.45 px (30 frames, two sizes); 1 px
    np.testing.assert_allclose(_centre_of(frames[j]), want, atol=1.0)
    # provenance: the comment tag, read back by ffmpeg
    probe = subprocess.run([imageio_ffmpeg.get_ffmpeg_exe(), "-hide_banner", "-i", str(out)],
                           capture_output=True, text=True)  # fmt: skip
    assert f"omnirobot {__version__} animate: 11 frames" in probe.stderr


def test_gif_decoded_frame_shows_the_robot_where_the_run_was(omni3, tmp_path):
    anim = an.animate(omni3, fps=FPS, size=SMALL, centre_color=MAGENTA)
    out = tmp_path / "run.gif"
    an.save_animation(anim, out)
    with Image.open(out) as gif:
        assert gif.n_frames == anim.n_frames and gif.size == SMALL
        assert gif.info["duration"] == 100  # ms, 1 / 10 fps
        assert gif.info["comment"].decode().startswith(f"omnirobot {__version__} animate")
        gif.seek(7)
        rgb = np.asarray(gif.convert("RGB"))
    want = anim.world_to_pixel(omni3.q[anim.indices[0, 7], :2])
    # a palette of 256 colours per frame keeps the dot's saturated core: as exact as the
    # rendered frame (DOT_TOL)
    np.testing.assert_allclose(_centre_of(rgb), want, atol=DOT_TOL)


def test_existing_file_is_kept(omni3, tmp_path):
    anim = an.animate(omni3, fps=2.0, size=SMALL)
    out = tmp_path / "a.gif"
    out.write_bytes(b"keep")
    with pytest.raises(FileExistsError):
        an.save_animation(anim, out)
    assert out.read_bytes() == b"keep"
    an.save_animation(anim, out, overwrite=True)
    assert out.read_bytes()[:6] == b"GIF89a"
    with pytest.raises(ValueError, match=r"out: the suffix must be one of \.mp4, \.gif"):
        an.save_animation(anim, tmp_path / "a.avi")


def test_result_animate_and_notebook(omni3):
    anim = omni3.animate(fps=2.0, size=(200, 180))
    assert isinstance(anim, an.RobotAnimation) and anim.n_frames == 3
    html = anim._repr_html_()  # the JavaScript player, one PNG per frame
    assert "<img id=" in html and html.count("data:image/png;base64,") == 3


def test_plant_without_wheels_is_refused(tmp_path):
    record = {"plant": {"type": "pendulum", "params": {}}, "controller": {"type": "ctc"}}
    cols = {n: np.zeros(3) for n in ("t", "x", "y", "phi", "x_ref", "y_ref", "phi_ref", "u1")}
    with pytest.raises(ValueError, match="plant 'pendulum' has no wheel table"):
        an.animation_run(RunFiles(path=tmp_path, columns=cols, config=record))


# ---------------------------------------------------------------------------
# omnirobot animate
# ---------------------------------------------------------------------------


def test_cli_writes_gif_and_sidecar(folders, tmp_path):
    out = tmp_path / "both.gif"
    args = ["animate", str(folders / "omni3"), str(folders / "mecanum"), "--out", str(out),
            "--fps", "4", "--speed", "2", "--layout", "side"]  # fmt: skip
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.stderr
    assert "wrote" in result.stdout and "3 frames" in result.stdout  # floor(1*4/2) + 1
    with Image.open(out) as gif:
        assert gif.n_frames == 3
    record = json.loads((tmp_path / "both.gif.json").read_text())
    assert record["omnirobot_version"] == __version__ and record["layout"] == "side"
    assert [r["platform"] for r in record["runs"]] == ["omni3", "mecanum4"]
    for r, name in zip(record["runs"], ("omni3", "mecanum"), strict=True):
        assert r["source"] == str((folders / name).resolve())
        digest = hashlib.sha256((folders / name / "timeseries.csv").read_bytes()).hexdigest()
        assert r["sha256"]["timeseries.csv"] == digest
    # the same command again refuses to replace the file, --overwrite replaces it
    again = CliRunner().invoke(app, args)
    assert again.exit_code == 2 and "pass --overwrite" in again.stderr
    assert CliRunner().invoke(app, [*args, "--overwrite"]).exit_code == 0


def test_cli_frame_png_is_the_rendered_frame(folders, tmp_path):
    out = tmp_path / "frame.png"
    args = ["animate", str(folders / "mecanum"), "--out", str(out), "--frame", "0.5"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.stderr
    anim = an.animate([folders / "mecanum"])
    j = an.frame_at(anim, 0.5)
    assert j == 12 and "frame 12 at t = 0.48 s" in result.stdout  # 0.48 and 0.52: the first
    with Image.open(out) as png:
        assert png.text["Software"] == f"omnirobot {__version__}"
        np.testing.assert_array_equal(np.asarray(png.convert("RGB")), anim.frame_rgb(j))
    assert json.loads((tmp_path / "frame.png.json").read_text())["frame"] == j


def _bad_cases(folders: Path, tmp: Path):
    run = str(folders / "omni3")
    (tmp / "taken.mp4").write_bytes(b"")
    (tmp / "folder.gif").mkdir()
    gif = str(tmp / "x.gif")
    return [
        ([run], "--out: missing"),
        ([run, "--out", str(tmp / "x.avi")], "--out: the suffix must be one of .mp4, .gif"),
        ([run, "--out", str(tmp / "x.png")], "--out: the suffix must be one of .mp4, .gif"),
        ([run, "--out", gif, "--frame", "0.5"], "--out: with --frame the suffix must be .png"),
        ([run, "--out", str(tmp / "x.png"), "--frame", "-1"], "--frame: must be a time >= 0"),
        ([run, "--out", str(tmp / "x.png"), "--frame", "2"], "--frame: the time must be in [0, 1]"),
        ([run, "--out", str(tmp / "x")], "--out: the suffix must be one of .mp4, .gif"),
        ([run, "--out", gif, "--speed", "0"], "--speed: must be a number > 0"),
        ([run, "--out", gif, "--speed", "fast"], "--speed: must be a number > 0"),
        ([run, "--out", gif, "--speed", "inf"], "--speed: must be a number > 0"),
        ([run, "--out", gif, "--fps", "0"], "--fps: must be a number in [1, 60]"),
        ([run, "--out", gif, "--fps", "1e6"], "--fps: must be a number in [1, 60]"),
        ([run, "--out", gif, "--speed", "1e-7"], "--fps, --speed: 1 s at 25 frames/s"),
        ([run, "--out", gif, "--speed", "0.01"], "a GIF holds at most 1500 frames"),
        ([run, "--out", gif, "--layout", "grid"], "--layout: must be one of overlay, side"),
        ([run, "--out", gif, "--u-scale", "-3"], "--u-scale: must be a number > 0"),
        ([run, "--out", str(tmp / "taken.mp4")], "exists; pass --overwrite to replace it"),
        ([run, "--out", str(tmp / "folder.gif")], "is a folder; give a file name"),
        ([str(tmp), "--out", gif], "RUN_DIR: "),
        ([str(tmp / "nope"), "--out", gif], "RUN_DIR: "),
    ]


def test_cli_bad_input_exits_2_with_one_line(folders, tmp_path):
    for args, message in _bad_cases(folders, tmp_path):
        result = CliRunner().invoke(app, ["animate", *args])
        assert result.exit_code == 2, (args, result.stdout, result.stderr)
        assert isinstance(result.exception, SystemExit), args  # no traceback
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (args, result.stderr)
        assert message in lines[0], (args, lines[0])
    assert not (tmp_path / "x.gif").exists()
