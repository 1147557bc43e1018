"""``--no-run-plots``: the runs of a sweep draw no plots of their own (scenario key ``plots = false``,
a good part of a short run's time), everything else they write is as before, byte for byte,
and the sweep's own plots are drawn as ever; ``cpm-traffic report`` draws a run's plots later."""

import pandas as pd

from tests.sweep.conftest import cli, comparable, summary_without_wall_clock

CSVS = ("commands.csv", "states.csv", "events.csv")
RUN_PLOTS = ("paths.png", "tracking_error.png", "speed.png")


def test_no_run_plots_leaves_the_runs_outputs_but_their_plots(small_local, small_file, tmp_path):
    _, with_plots = small_local
    p = cli("sweep", small_file, "--jobs", 2, "--no-run-plots", "--out", tmp_path, "-q")
    assert p.returncode == 0, p.stderr
    sdir = tmp_path / "small"
    for key in (f"seed={s}" for s in range(4)):
        assert all((with_plots / key / png).is_file() for png in RUN_PLOTS), key
        assert not list((sdir / key).glob("*.png")), key
        assert "plots = false" in (sdir / key / "scenario.toml").read_text()
        assert summary_without_wall_clock(sdir / key) == summary_without_wall_clock(with_plots / key), key
        for name in CSVS:
            assert (sdir / key / name).read_bytes() == (with_plots / key / name).read_bytes(), (key, name)
    assert (sdir / "plot_seed.png").stat().st_size > 10_000
    pd.testing.assert_frame_equal(comparable(pd.read_csv(sdir / "sweep.csv")),
                                  comparable(pd.read_csv(with_plots / "sweep.csv")))
    # the plots can be drawn afterwards from the run's folder
    cli("report", sdir / "seed=0", check_rc=0)
    assert all((sdir / "seed=0" / png).stat().st_size > 1_000 for png in RUN_PLOTS)
