"""Scenario: fields by their dotted names, set with the Rust validation, round trips."""

import pytest

import nodswarm
from conftest import run_cli


def test_the_default_scenario_reads_its_fields_by_their_names_in_the_file():
    s = nodswarm.Scenario.default()
    # deploy/scenarios/default.toml: u = 1.3, 12 robots, initial = [50, 10], 120 s at 0.05 s.
    assert s["model.u"] == 1.3
    assert s.get("robots.count") == 12
    assert s["trash.initial"] == [50, 10]
    assert s["trash.initial[1]"] == 10
    assert s["model.policy"] == "nod"
    assert s.ticks == 2400  # 120 s / 0.05 s
    assert "model.u" in s.keys() and "model.u" in s
    with pytest.raises(KeyError, match="model.nothing is not in the scenario"):
        s["model.nothing"]


def test_a_value_set_is_read_back_and_survives_the_toml_round_trip():
    s = nodswarm.Scenario.default()
    s["model.u"] = 1.4
    s.set("trash.initial[0]", 20)
    s["model.policy"] = "threshold"
    assert (s["model.u"], s["trash.initial"], s["model.policy"]) == (1.4, [20, 10], "threshold")
    back = nodswarm.Scenario.from_toml(s.to_toml())
    assert back == s and back["model.u"] == 1.4
    assert nodswarm.Scenario.from_dict(s.to_dict()) == s
    assert nodswarm.Scenario.default() != s


def test_an_integer_for_a_real_field_is_taken_as_the_file_takes_it():
    s = nodswarm.Scenario.default()
    s["duration_s"] = 90  # `duration_s = 90` in a file is 90.0 s
    assert s["duration_s"] == 90.0 and s.ticks == 1800


def test_values_that_only_fit_together_are_set_at_once_or_not_at_all():
    s = nodswarm.Scenario.default()
    # The trash event at 60 s lies past a 20 s end: refused alone, taken with the events.
    with pytest.raises(ValueError, match=r"^scenario: trash\.events\[0\]\.t_s: must be within the run"):
        s["duration_s"] = 20.0
    with pytest.raises(ValueError):
        s.update({"robots.count": 4, "duration_s": 20.0})
    assert s == nodswarm.Scenario.default()
    s.update({"duration_s": 20.0, "trash.events": []})
    assert s.ticks == 400
    # As --duration: the events after the end go.
    short = nodswarm.Scenario.default().with_duration(20.0)
    assert short == s
    with pytest.raises(ValueError, match=r"^scenario: duration_s: .* \(from --duration\)$"):
        nodswarm.Scenario.default().with_duration(-1.0)


def test_a_negative_u_raises_value_error_naming_the_field_and_its_range_and_keeps_the_old_value():
    s = nodswarm.Scenario.default()
    with pytest.raises(ValueError) as e:
        s["model.u"] = -1.0
    # The scenario's check: u must be in (0, 10^4].
    assert str(e.value) == "scenario: model.u: must be a finite number in (0, 10000] (got -1)"
    assert s["model.u"] == 1.3


def test_an_unknown_field_or_a_wrong_type_is_refused_as_in_a_file():
    s = nodswarm.Scenario.default()
    with pytest.raises(ValueError, match=r"^scenario: model\.speed: speed is not a field of \[model\]"):
        s["model.speed"] = 1.0
    with pytest.raises(ValueError, match=r"^scenario: robots\.count: .*a whole number"):
        s["robots.count"] = 1.5
    with pytest.raises(ValueError, match=r"^scenario: model\.policy: "):
        s["model.policy"] = "greedy"
    with pytest.raises(TypeError):
        s["model.u"] = None


def test_the_value_error_equals_the_clis_message_for_the_same_value_in_a_file(
    nodswarm_bin, tmp_path
):
    s = nodswarm.Scenario.default()
    text = s.to_toml().replace("u = 1.3\n", "u = -1.0\n", 1)
    assert "u = -1.0" in text
    bad = tmp_path / "bad.toml"
    bad.write_text(text)
    done = run_cli(nodswarm_bin, "sim", "--scenario", str(bad), "--out", str(tmp_path / "o"), check=False)
    assert done.returncode == 2
    with pytest.raises(ValueError) as e:
        s["model.u"] = -1.0
    assert done.stderr.strip().splitlines()[-1] == f"nodswarm: {e.value}"
    with pytest.raises(ValueError) as e:
        nodswarm.Scenario.load(bad)
    assert done.stderr.strip().splitlines()[-1] == f"nodswarm: {e.value}"


def test_a_scenario_file_is_loaded_and_a_bad_one_names_the_file_and_line(tmp_path):
    good = tmp_path / "good.toml"
    good.write_text(nodswarm.DEFAULT_SCENARIO_TOML)
    assert nodswarm.Scenario.load(good) == nodswarm.Scenario.default()
    bad = tmp_path / "bad.toml"
    bad.write_text(nodswarm.DEFAULT_SCENARIO_TOML.replace("count = 12 ", "count = -3 ", 1))
    with pytest.raises(ValueError, match=rf"robots\.count: .*\({bad}, line \d+\)"):
        nodswarm.Scenario.load(bad)
