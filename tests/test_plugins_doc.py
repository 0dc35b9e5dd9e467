"""docs/plugins.md cannot rot: its python code blocks run, in order, as one module (they hold
their own checks), and its toml blocks are valid ``[controller]`` tables of a scenario."""

from __future__ import annotations

import re
import sys
import tomllib
import types
from pathlib import Path

import pytest

from safety_sim.plugins import BRAKING_MODELS, POLICIES
from safety_sim.scenario import SCENARIO_DIR, ScenarioError, parse_scenario

DOC = Path(__file__).resolve().parents[1] / "docs" / "plugins.md"
BLOCK = re.compile(r"^```(\w+)\n(.*?)^```$", re.M | re.S)
MODULE = "plugins_doc_example"


def _blocks(lang: str) -> list[str]:
    return [code for kind, code in BLOCK.findall(DOC.read_text()) if kind == lang]


@pytest.fixture(scope="module")
def doc_module():
    """The python blocks executed as one module (registered as a module: dataclasses and the
    scenario loader's type hints look their module up)."""
    code = "\n".join(_blocks("python"))
    module = types.ModuleType(MODULE)
    module.__file__ = str(DOC)
    sys.modules[MODULE] = module
    try:
        exec(compile(code, str(DOC), "exec"), module.__dict__)
        yield module
    finally:
        sys.modules.pop(MODULE, None)


def test_the_doc_has_its_worked_examples():
    python = "\n".join(_blocks("python"))
    for needle in ("@cfunc(C_SIGNATURE)", "python_step_function(", "@POLICIES.register(",
                   "@BRAKING_MODELS.register(", "run_scenario("):  # fmt: skip
        assert needle in python, needle
    assert len(_blocks("toml")) >= 1


def test_the_python_blocks_run(doc_module):
    """Each block checks itself (asserts); here: what they registered, and the run's summary."""
    for name in ("speed_capped", "stale_hold"):
        assert name in POLICIES
    for name in ("derated", "shoulder_load"):
        assert name in BRAKING_MODELS
    assert doc_module.summary["plugins"]["policy"] == "stale_hold (python)"


def test_the_toml_blocks_select_the_plugins(doc_module):
    base = tomllib.loads((SCENARIO_DIR / "paper_fig5_approach.toml").read_text())
    for text in _blocks("toml"):
        controller = tomllib.loads(text)["controller"]
        scenario = parse_scenario({**base, "controller": controller}, "docs/plugins.md")
        assert scenario.controller.mode == controller["mode"]
        assert scenario.controller.params == controller.get("params", {})
    # the error the doc quotes for a misspelt parameter
    bad = {**controller, "params": {"hold": 0.2}}
    msg = "controller.params.hold: unknown field; allowed hold_s"
    assert msg in DOC.read_text()
    with pytest.raises(ScenarioError, match=re.escape(msg)):
        parse_scenario({**base, "controller": bad}, "docs/plugins.md")
