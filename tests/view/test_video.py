"""Videos: the start of the default scenario by one command; a followed gif window."""

import imageio.v2 as imageio
import imageio_ffmpeg
import pytest

from cpm_traffic.cli import main
from tests.view.conftest import cli


@pytest.mark.parametrize("to, frames", [(10, 51), pytest.param(60, 300, marks=pytest.mark.slow)])
def test_the_start_of_a_run_as_mp4_by_one_command(default_run, tmp_path, to, frames):
    """The first seconds (in the default suite) or the whole first minute (``slow``) as an mp4."""
    out = tmp_path / "start.mp4"
    proc = cli("view", default_run, "--video", out, "--to", to, "--fps", 5, "-q")
    assert proc.stdout.strip() == str(out)
    # every 10th 20 ms tick from 0 to --to, both ends included; the 60 s run's last tick is 59.98 s
    got, seconds = imageio_ffmpeg.count_frames_and_secs(str(out))
    assert got == frames
    assert abs(seconds - frames / 5) < 0.05


def test_a_followed_gif_window(default_run, tmp_path):
    out = tmp_path / "car3.gif"
    cli("view", default_run, "--video", out, "--from", 10, "--to", 12, "--follow", 3, "--fps", 5, "-q")
    gif = imageio.mimread(out)
    assert len(gif) == 11  # 10.0, 10.2, ... 12.0 s
    assert gif[0].shape[:2] == (960, 960)
    assert (gif[0] != gif[-1]).any()


def test_bad_video_options_are_one_line_and_status_2(default_run, tmp_path, capsys):
    """Checked before a frame is drawn: in this process, through the command line's entry point."""
    for args, text in (((("--video", str(tmp_path / "x.avi"))), ".mp4 or .gif"),
                       (("--follow", "999"), "no such car"),
                       (("--from", "500"), "no states between")):
        assert main(["view", str(default_run), *args]) == 2
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1, err
