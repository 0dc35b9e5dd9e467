"""The scenario format as data (safety_sim.schema): the committed JSON Schema and
docs/scenarios.md are what the code generates, every library scenario validates, bad ones do
not, and ``new`` writes a template that loads."""

from __future__ import annotations

import json
import tomllib

import jsonschema
import pytest

from safety_sim.cli import main
from safety_sim.scenario import SCENARIO_DIR, load_scenario
from safety_sim.schema import DOCS_PATH, SCHEMA_PATH, json_schema, markdown

LIBRARY = sorted(SCENARIO_DIR.glob("*.toml"))
VALIDATOR = jsonschema.Draft202012Validator(json_schema())


def test_the_committed_schema_and_docs_are_current():
    assert json.loads(SCHEMA_PATH.read_text()) == json_schema(), "run: python -m safety_sim schema"
    assert DOCS_PATH.read_text() == markdown(), "run: python -m safety_sim schema"


@pytest.mark.parametrize("path", LIBRARY, ids=lambda p: p.stem)
def test_every_library_scenario_validates_and_names_its_schema(path):
    assert path.read_text().splitlines()[0] == "#:schema ./scenario.schema.json"
    VALIDATOR.validate(tomllib.loads(path.read_text()))


@pytest.mark.parametrize(
    "change",
    [
        lambda t: t["task"].update(lenght_m=0.7),  # a misspelt key
        lambda t: t["task"].update(start_m=[0.4, 0.2]),  # two numbers for three
        lambda t: t.update(duration_s="long"),  # a string for a number
        lambda t: t["controller"].update(mode="fast"),  # not a policy
        lambda t: t["human"]["phases"][0].update(kind="run"),  # not a phase kind
        lambda t: t.update(expect={"stopped": True}),  # not an expectation
    ],
)
def test_a_bad_scenario_does_not_validate(change):
    table = tomllib.loads((SCENARIO_DIR / "paper_fig5_approach.toml").read_text())
    change(table)
    assert not VALIDATOR.is_valid(table)


def test_new_writes_a_commented_template_that_loads_and_validates(tmp_path, capsys):
    path = tmp_path / "mine.toml"
    assert main(["new", "my_first", "--out", str(path)]) == 0
    text = path.read_text()
    assert text.startswith(f"#:schema {SCHEMA_PATH.resolve()}") and text.count("#") > 8
    VALIDATOR.validate(tomllib.loads(text))
    assert load_scenario(str(path)).name == "my_first"
    assert main(["new", "my_first", "--out", str(path)]) == 2  # never overwrites
    assert main(["new", "../escape"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("safety_sim: error: new") for line in err)
