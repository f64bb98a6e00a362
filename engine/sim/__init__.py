"""Simulation of the digital twin: scene assembly (MjSpec), rollout backends (CPU
``mujoco.rollout`` / GPU MJX), the paper's objective and metrics. See docs/sim.md."""

from .objective import EpisodeMetrics, Score, aggregate, score, tracking_error, valid_steps
from .problem import Problem, load_problem
from .rollout import CPURollout, MJXRollout, RolloutBackend, Trajectory, make_backend, make_variants
from .scene import Reference, SceneError, SimObject, SimScene, build_scene, classify_motion

__all__ = ["CPURollout", "EpisodeMetrics", "MJXRollout", "Problem", "Reference",
           "RolloutBackend", "SceneError", "Score", "SimObject", "SimScene", "Trajectory",
           "aggregate", "build_scene", "classify_motion", "load_problem", "make_backend",
           "make_variants", "score", "tracking_error", "valid_steps"]
