"""Reference motion for the simulated G1: whole-body IK, a stepping gait, and a frame planner."""

from omega0.sim.motion.gait import GaitConfig, GaitGenerator
from omega0.sim.motion.ik import NOMINAL_POSTURE, IKConfig, IKTargets, WholeBodyIK, get_ik_config
from omega0.sim.motion.planner import Frame, MotionPlanner, PlannerConfig, ReferenceStream

__all__ = [
    "Frame", "GaitConfig", "GaitGenerator", "IKConfig", "IKTargets", "MotionPlanner", "NOMINAL_POSTURE",
    "PlannerConfig", "ReferenceStream", "WholeBodyIK", "get_ik_config",
]
