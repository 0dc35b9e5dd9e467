import tomllib

import pytest

from safety_sim.errors import ScenarioError
from safety_sim.scenario import SCENARIO_DIR, list_scenarios, load_scenario, parse_scenario
from safety_sim.sensing.specs import CameraSpec


def _base():
    return tomllib.loads((SCENARIO_DIR / "paper_fig5_approach.toml").read_text())


def test_every_scenario_file_loads_with_description_seed_and_expectations():
    scenarios = list_scenarios()
    assert {"paper_fig5_approach", "paper_fig6_work_nearby"} <= {s.name for s in scenarios}
    for s in scenarios:
        assert s.description and isinstance(s.seed, int) and s.expect


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda t: t["controller"].update(mode="magic"), "controller.mode"),
        (lambda t: t.update(duration_s=-1), "duration_s"),
        (lambda t: t.update(duration_s="long"), "duration_s"),
        (lambda t: t["controller"].update(speed=3), "controller.speed"),
        (lambda t: t["human"]["phases"][1].pop("to_m"), "human.phases[1].to_m"),
        (lambda t: t["human"]["phases"][0].update(kind="fly"), "human.phases[0].kind"),
        (lambda t: t["task"].update(start_m=[1, 2]), "task.start_m"),
        (lambda t: t.pop("seed"), "seed"),
        (lambda t: t["expect"].update(be_nice=True), "expect.be_nice"),
        (lambda t: t["expect"].update(min_path_progress_m="far"), "expect.min_path_progress_m"),
        (lambda t: t.update(sensing={"camera_pos_m": [1, 2]}), "sensing.camera_pos_m"),
        (lambda t: t.update(sensing={"width_px": 4}), "sensing.width_px"),
        (lambda t: t.update(sensing={"pixel_dropout_prob": 2.0}), "sensing.pixel_dropout_prob"),
        (lambda t: t.update(sensing={"outages_s": [[2.0, 1.0]]}), "sensing.outages_s[0]"),
        (lambda t: t.update(sensing={"pos_m": [1, 2, 3]}), "sensing.pos_m"),
        (lambda t: t.update(duration_s=float("inf")), "duration_s"),
        (lambda t: t["human"].update(heading_deg=float("nan")), "human.heading_deg"),
        (lambda t: t["human"].update(start_xy_m=[float("nan"), 0.0]), "human.start_xy_m[0]"),
        (
            lambda t: t["human"]["phases"][1].update(speed_m_s=float("inf")),
            "human.phases[1].speed_m_s",
        ),
        (lambda t: t["task"].update(start_m=[0.4, float("nan"), 0.4]), "task.start_m[1]"),
        (lambda t: t.update(name="../../escape"), "name"),
    ],
)
def test_bad_fields_are_named(mutate, field):
    table = _base()
    mutate(table)
    with pytest.raises(ScenarioError) as err:
        parse_scenario(table)
    msg = str(err.value)
    assert msg.startswith(field) and "\n" not in msg


def test_choice_errors_list_allowed_values():
    table = _base()
    table["controller"]["mode"] = "magic"
    with pytest.raises(ScenarioError, match="allowed braking_qp, iso_ssm, none, zones"):
        parse_scenario(table)


def test_unknown_name_lists_available():
    with pytest.raises(ScenarioError, match="available: .*paper_fig5_approach"):
        load_scenario("nope")


def test_a_path_is_a_file_and_nothing_else_a_bare_name_is_the_library(tmp_path, monkeypatch):
    with pytest.raises(ScenarioError, match="no such file"):
        load_scenario(str(tmp_path / "nowhere" / "paper_fig5_approach.toml"))
    monkeypatch.chdir(tmp_path)  # no paper_fig5_approach.toml here
    with pytest.raises(ScenarioError, match="no such file .*bare name 'paper_fig5_approach'"):
        load_scenario("paper_fig5_approach.toml")
    (tmp_path / "paper_fig5_approach").write_text("not toml")  # a file with a bare name's name
    assert load_scenario("paper_fig5_approach").name == "paper_fig5_approach"  # the library's
    assert load_scenario(str(SCENARIO_DIR / "paper_fig5_approach.toml")).seed == 5


def test_an_existing_file_loads_whatever_its_suffix(tmp_path):
    f = tmp_path / "my_scenario.txt"
    f.write_text((SCENARIO_DIR / "paper_fig5_approach.toml").read_text())
    assert load_scenario(str(f)).name == "paper_fig5_approach"


def test_the_flat_sensing_keys_are_the_camera_data_sheet():
    """``source = "camera"``: CameraSpec's fields as flat ``[sensing]`` keys (the pose with a
    ``camera_`` prefix), the rest from the data sheet; rate, latency and faults from the spec."""
    table = {k: v for k, v in _base().items() if k != "cell"}
    table["sensing"] = {"source": "camera", "width_px": 64, "camera_pos_m": [1.0, 2.0, 3.0]}
    table["sensing"] |= {"rate_hz": 15.0, "pixel_dropout_prob": 0.1}
    sensing = parse_scenario(table).sensing
    (camera,) = sensing.sensor_specs(t_acq_s=0.05)
    assert camera.width_px == 64 and camera.pos_m == sensing.camera_pos_m == (1.0, 2.0, 3.0)
    assert (camera.rate_hz, camera.latency_s, camera.faults.dropout_prob) == (15.0, 0.05, 0.1)
    assert camera.height_px == CameraSpec().height_px and camera.name == "camera"
    assert sensing.camera_target_m == CameraSpec().target_m
