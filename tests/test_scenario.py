import tomllib

import pytest

from safety_sim.errors import ScenarioError
from safety_sim.scenario import SCENARIO_DIR, list_scenarios, load_scenario, parse_scenario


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
