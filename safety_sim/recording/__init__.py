"""Rerun recordings of safety_sim runs: the only package that imports rerun.

``RerunRecorder`` is a ``safety_sim.records.RunObserver``; ``default_blueprint()`` is the viewer
layout it sends; ``paths`` names every entity; ``readback`` reads a recorded series back.
"""

from safety_sim.recording import paths
from safety_sim.recording.blueprint import default_blueprint
from safety_sim.recording.recorder import RerunRecorder

__all__ = ["RerunRecorder", "default_blueprint", "paths"]
