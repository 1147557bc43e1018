"""Videos: the default scenario's first minute by one command; a followed gif window."""

import imageio.v2 as imageio
import imageio_ffmpeg

from tests.view.conftest import cli


def test_the_first_minute_as_mp4_by_one_command(default_run, tmp_path):
    out = tmp_path / "first_minute.mp4"
    proc = cli("view", default_run, "--video", out, "--to", 60, "--fps", 5, "-q")
    assert proc.stdout.strip() == str(out)
    frames, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert frames == 300  # 60 s of 20 ms ticks (0 .. 59.98 s), every 10th
    assert abs(seconds - 60.0) < 0.05


def test_a_followed_gif_window(default_run, tmp_path):
    out = tmp_path / "car3.gif"
    cli("view", default_run, "--video", out, "--from", 10, "--to", 12, "--follow", 3, "--fps", 5, "-q")
    gif = imageio.mimread(out)
    assert len(gif) == 11  # 10.0, 10.2, ... 12.0 s
    assert gif[0].shape[:2] == (960, 960)
    assert (gif[0] != gif[-1]).any()


def test_bad_video_options_are_one_line_and_status_2(default_run, tmp_path):
    for args, text in (((("--video", tmp_path / "x.avi")), ".mp4 or .gif"),
                       (("--follow", 999), "no such car"),
                       (("--from", 500), "no states between")):
        proc = cli("view", default_run, *args, check=False)
        assert proc.returncode == 2, proc.stderr
        assert text in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
