"""sim and read_run: the reference's tables, bit-identical to `nodswarm sim`'s files."""

import io
import json

import pandas as pd
import pytest

import nodswarm
from conftest import run_cli


def short(seed=None):
    """The default scenario cut to 20 s (400 ticks), the trash event at 60 s dropped."""
    s = nodswarm.Scenario.default().with_duration(20.0)
    assert s["trash.events"] == []
    if seed is not None:
        s["seed"] = seed
    return s


def without_wall(summary):
    """The summary without its wall-clock figures, which differ from run to run."""
    return {k: v for k, v in summary.items() if k != "wall"}


def test_sim_returns_the_summary_and_every_table_with_the_files_columns():
    r = nodswarm.sim(short(), seed=3, progress=False)
    # 400 ticks of 0.05 s, 12 robots.
    assert r.summary["ticks"] == 400 and r.summary["finished"] and r.summary["agents"] == 12
    assert set(r.tables) == set(nodswarm.TABLES)
    assert list(r.trajectories.columns[:5]) == ["t_s", "tick", "agent", "x", "y"]
    # A row per robot every 5 ticks, ticks 0 to 400: 81 x 12.
    assert len(r.trajectories) == 81 * 12
    assert len(r.agents) == 12
    for name in nodswarm.TABLES:
        header = r.csv_bytes(name).split(b"\n", 1)[0].decode()
        assert list(r.table(name).columns) == header.split(",")
    assert r.scenario["seed"] == 3


def test_sim_takes_the_seed_and_policy_and_refuses_a_bad_policy_with_the_clis_message():
    a = nodswarm.sim(short(), seed=3, progress=False)
    b = nodswarm.sim(short(), seed=3, progress=False)
    c = nodswarm.sim(short(), seed=4, progress=False)
    assert a.csv_bytes("trajectories") == b.csv_bytes("trajectories")
    assert a.csv_bytes("trajectories") != c.csv_bytes("trajectories")
    fixed = nodswarm.sim(short(), seed=3, policy="fixed", progress=False)
    # A fixed robot never switches patch.
    assert fixed.summary["switches_total"] == 0
    with pytest.raises(ValueError, match=r"^scenario: model\.policy: "):
        nodswarm.sim(short(), policy="greedy")
    with pytest.raises(ValueError, match=r"--trajectory-every 3: must be a multiple"):
        nodswarm.sim(short(), trajectory_every=3)


def test_sim_equals_the_files_of_nodswarm_sim_byte_for_byte(nodswarm_bin, tmp_path):
    scenario = tmp_path / "short.toml"
    scenario.write_text(short().to_toml())
    out = tmp_path / "cli"
    run_cli(nodswarm_bin, "sim", "--scenario", str(scenario), "--seed", "5", "--out", str(out))
    r = nodswarm.sim(nodswarm.Scenario.load(scenario), seed=5, progress=False)
    for name in nodswarm.TABLES:
        on_disk = (out / f"{name}.csv").read_bytes()
        assert r.csv_bytes(name) == on_disk, f"{name}.csv differs"
        pd.testing.assert_frame_equal(r.table(name), pd.read_csv(out / f"{name}.csv"))
    assert without_wall(r.summary) == without_wall(json.loads((out / "summary.json").read_text()))
    assert r.scenario == nodswarm.Scenario.load(out / "scenario.toml")

    back = nodswarm.read_run(out)
    assert back.path == str(out)
    for name in nodswarm.TABLES:
        pd.testing.assert_frame_equal(back.table(name), r.table(name))
    assert without_wall(back.summary) == without_wall(r.summary)


def test_read_run_refuses_a_folder_that_is_not_a_runs(tmp_path):
    with pytest.raises(ValueError, match="is not a run's output folder"):
        nodswarm.read_run(tmp_path)


def test_a_progress_callback_is_called_and_its_exception_stops_the_run():
    calls = []

    def progress(done, total):
        calls.append((done, total))

    nodswarm.sim(short(), progress=progress)
    assert calls and calls[-1] == (400, 400)

    def stop(done, total):
        raise KeyboardInterrupt

    s = short()
    s["duration_s"] = 600.0  # 12 000 ticks: long enough to be stopped
    with pytest.raises(KeyboardInterrupt):
        nodswarm.sim(s, progress=stop)


def test_sim_into_a_folder_keeps_it_and_refuses_one_holding_results_as_the_cli_does(tmp_path):
    out = tmp_path / "run"
    r = nodswarm.sim(short(), seed=3, out=out, progress=False)
    assert r.path == str(out) and (out / "trajectories.csv").read_bytes() == r.csv_bytes("trajectories")
    with pytest.raises(ValueError, match=r"^--out "):
        nodswarm.sim(short(), out=out, progress=False)
    again = nodswarm.sim(short(), seed=4, out=out, replace=True, progress=False)
    assert again.scenario["seed"] == 4


def test_to_polars_reads_the_same_bytes_into_the_same_columns():
    pl = pytest.importorskip("polars", reason="polars is not installed")
    r = nodswarm.sim(short(), seed=3, progress=False)
    frames = r.to_polars()
    for name in nodswarm.TABLES:
        assert isinstance(frames[name], pl.DataFrame)
        assert frames[name].columns == list(r.table(name).columns)
        assert frames[name].height == len(r.table(name))


def test_a_tqdm_bar_counts_the_ticks_when_tqdm_is_installed(capsys):
    pytest.importorskip("tqdm", reason="tqdm is not installed")
    r = nodswarm.sim(short(), seed=3, progress=True)
    assert r.summary["ticks"] == 400
    # tqdm draws on stderr; leave=False clears the bar at the end.
    assert "ticks" in capsys.readouterr().err
