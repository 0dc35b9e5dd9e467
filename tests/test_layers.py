"""Layers without back edges: the configuration imports no implementation, policies no sensing."""

import subprocess
import sys

CONFIG = {"safety_sim", "safety_sim.cell", "safety_sim.errors", "safety_sim.kernel_cache",
          "safety_sim.plugins", "safety_sim.scenario", "safety_sim.script",
          "safety_sim.sensing", "safety_sim.sensing.specs", "safety_sim.overrides"}  # fmt: skip


def _modules_after(statement: str) -> set[str]:
    code = f"import sys\n{statement}\nprint('\\n'.join(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return set(out.stdout.split())


def test_the_configuration_imports_no_implementation():
    mods = _modules_after("import safety_sim.scenario, safety_sim.overrides")
    ours = {m for m in mods if m.startswith("safety_sim")}
    assert ours <= CONFIG, sorted(ours - CONFIG)
    assert not {"numba", "mujoco", "rerun"} & mods


def test_policies_do_not_import_sensing():
    mods = _modules_after("import safety_sim.policies")
    assert not [m for m in mods if m.startswith(("safety_sim.sensing.", "safety_sim.recording"))
                and m != "safety_sim.sensing.specs"]  # fmt: skip
