import os
from pathlib import Path

import pytest

_SHARED = Path(__file__).resolve().parents[2] / "shared" / "menagerie"
if "MENAGERIE_ROOT" not in os.environ and _SHARED.exists():
    os.environ["MENAGERIE_ROOT"] = str(_SHARED)
os.environ.setdefault("MUJOCO_GL", "disable")


@pytest.fixture(scope="session")
def scene():
    from safety_sim.scene import build_scene

    return build_scene()
