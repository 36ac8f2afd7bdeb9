"""sweep and analyze: the runs table, and the model's analysis as the CLI computes it."""

import json

import pytest

import nodswarm
from conftest import run_cli

TINY = """
seeds = [4, 5]
[set]
duration_s = 5.0
"robots.count" = 4
[grid]
"model.policy" = ["nod", "fixed"]
"""


def test_a_tiny_sweep_returns_one_row_per_run(tmp_path):
    runs = nodswarm.sweep(TINY, out=tmp_path / "s", jobs=2)
    # 2 policies x 2 seeds.
    assert len(runs) == 4
    assert sorted(runs["run"]) == [0, 1, 2, 3]
    assert set(runs["policy"]) == {"nod", "fixed"}
    assert set(runs["seed"]) == {4, 5}
    # The same sweep into the same folder resumes: nothing runs again, the rows are the same.
    again = nodswarm.sweep(TINY, out=tmp_path / "s", jobs=2)
    assert again.equals(runs)


def test_a_sweep_reports_its_runs_done_of_its_runs_in_all(tmp_path):
    seen = []
    nodswarm.sweep(TINY, out=tmp_path / "s", jobs=2, progress=lambda done, of: seen.append((done, of)))
    counts = [done for done, of in seen if of]
    assert seen[-1] == (4, 4)
    assert counts == sorted(counts) and all(of == 4 for _, of in seen if of)
    # Resumed: the runs found are done from the start.
    again = []
    nodswarm.sweep(TINY, out=tmp_path / "s", progress=lambda done, of: again.append((done, of)))
    assert again and all(x == (4, 4) for x in again if x[1])


def test_a_sweep_from_a_spec_file_into_a_temporary_folder(tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    runs = nodswarm.sweep(spec)
    assert len(runs) == 4


def test_a_sweep_refuses_jobs_0_and_a_bad_spec_with_the_clis_messages(tmp_path):
    with pytest.raises(ValueError, match="^--jobs: value 0 must be at least 1$"):
        nodswarm.sweep(TINY, out=tmp_path / "a", jobs=0)
    with pytest.raises(ValueError, match="model.sigma"):
        nodswarm.sweep('seeds = 2\n[grid]\n"model.sigma" = [0.1, -1.0]\n', out=tmp_path / "b")


def test_thresholds_are_symmetric_folds_of_the_default_model():
    t = nodswarm.analyze.thresholds()
    # B(z) is odd, so the folds come in pairs (z, b), (-z, -b), and the switch down is
    # the switch up mirrored; at the CLI's defaults (u 1.3, K_x 3) a committed robot
    # switches at |b| = 0.2587 (docs/model.md), with six folds.
    assert len(t["folds"]) == 6
    assert t["switch_down_b"] == pytest.approx(-t["switch_up_b"], abs=1e-12)
    assert t["switch_down_b"] == pytest.approx(-0.2587, abs=1e-4)
    with pytest.raises(ValueError, match=r"^--u: must be a finite number > 0 \(got -1\)$"):
        nodswarm.analyze.thresholds(u=-1.0)


def test_the_pitchfork_is_at_u_equal_d_and_subcritical_at_the_defaults():
    p = nodswarm.analyze.pitchfork()
    # u* = d = 1; the cubic's closed form -2d/K_z - 3K_x(1 - k rho)/sigma^2
    # = -1 - 9 (1 - 5) / 0.01 = 3599 > 0: subcritical.
    assert p["u_star"] == 1.0
    assert p["cubic_closed_form"] == pytest.approx(3599.0)
    assert p["cubic"] == pytest.approx(3599.0, rel=1e-5)
    assert p["kind"] == "subcritical"


def test_the_diagram_has_the_origin_and_two_committed_branches_past_the_pitchfork():
    d = nodswarm.analyze.diagram("u", 0.5, 2.0, steps=5)
    assert list(d.columns) == ["u", "z", "x", "stable"]
    at_2 = d[d["u"] == 2.0]
    # Past u* = 1 the origin is unstable and the two committed branches are stable,
    # mirrored in z.
    assert at_2["stable"].tolist() == [True, False, True]
    assert at_2["z"].iloc[0] == pytest.approx(-at_2["z"].iloc[2])
    with pytest.raises(ValueError, match="^--steps 1: must be 2 to 100000$"):
        nodswarm.analyze.diagram("u", 0.5, 2.0, steps=1)


@pytest.mark.parametrize("command", ["thresholds", "pitchfork", "sensitivity"])
def test_the_analysis_equals_the_clis_json(nodswarm_bin, command):
    cli = json.loads(run_cli(nodswarm_bin, "analyze", command, "--u", "1.6", "--kx", "0.11", "--json").stdout)
    assert getattr(nodswarm.analyze, command)(u=1.6, kx=0.11) == cli


def test_the_diagram_equals_the_clis_json(nodswarm_bin):
    args = ["analyze", "diagram", "--param", "b", "--from", "-0.5", "--to", "0.5", "--steps", "11", "--json"]
    cli = json.loads(run_cli(nodswarm_bin, *args).stdout)
    d = nodswarm.analyze.diagram("b", -0.5, 0.5, steps=11)
    assert d.attrs["params"] == cli["params"]
    assert d.rename(columns={"b": "param"}).to_dict("records") == cli["points"]


def test_the_sweep_equals_the_clis_runs_table(nodswarm_bin, tmp_path):
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY)
    run_cli(nodswarm_bin, "sweep", str(spec), "--out", str(tmp_path / "cli"), "--jobs", "2")
    ours = nodswarm.sweep(spec, out=tmp_path / "py", jobs=2)
    assert (tmp_path / "py" / "runs.csv").read_bytes() == (tmp_path / "cli" / "runs.csv").read_bytes()
    assert len(ours) == 4


def test_the_sensitivity_to_u_is_the_slope_of_the_switching_threshold():
    s = nodswarm.analyze.sensitivity()
    # The slope of b*(u) from two thresholds computed here, 1e-4 either side of u = 1.3.
    lo = nodswarm.analyze.thresholds(u=1.3 - 1e-4)["switch_down_b"]
    hi = nodswarm.analyze.thresholds(u=1.3 + 1e-4)["switch_down_b"]
    assert s["db_du"]["implicit_function"] == pytest.approx((hi - lo) / 2e-4, abs=1e-6)
    assert s["switch_fold"]["b"] == pytest.approx(nodswarm.analyze.thresholds()["switch_down_b"])


HEAD_ON = {
    "safety_radius_m": 0.15,
    "barrier_gain": 100,
    "robots": [
        {"p": [0, 0], "v_cmd": [0.2, 0.0], "speed_max_mps": 0.2},
        {"p": [0.17, 0.0], "v_cmd": [-0.2, 0.0], "speed_max_mps": 0.2},
        {"p": [1, 1], "v_cmd": [0.05, 0.01], "speed_max_mps": 0.2},
    ],
}


def test_the_safety_filter_slows_a_head_on_pair_and_leaves_a_free_robot_alone():
    v = nodswarm.analyze.safety_filter(HEAD_ON)
    assert v["infeasible"] == 0
    (v0x, _), (v1x, _), free = v["v_safe"]
    # The barrier on the pair, h = |d|^2 - r^2 with d = p0 - p1 = (-0.17, 0):
    # dh/dt = 2 d . (v0 - v1) >= -gamma h^3.
    h = 0.17**2 - 0.15**2
    assert 2 * -0.17 * (v0x - v1x) >= -100 * h**3 - 1e-12
    assert v0x < 0.2 and v1x > -0.2
    assert free == [0.05, 0.01]
    with pytest.raises(ValueError, match="safety_radius_m: must be a finite number > 0"):
        nodswarm.analyze.safety_filter({**HEAD_ON, "safety_radius_m": -1})


def test_the_safety_filter_equals_the_clis_json(nodswarm_bin, tmp_path):
    scene = tmp_path / "scene.json"
    scene.write_text(json.dumps(HEAD_ON))
    cli = json.loads(run_cli(nodswarm_bin, "analyze", "safety-filter", "--scene", str(scene), "--json").stdout)
    assert nodswarm.analyze.safety_filter(scene) == cli
