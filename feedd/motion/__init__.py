"""Motion: the gradient planner, workspace and speed limits, the scoop replay and the delivery poses.

Everything here is pure (numpy in, numpy out): no asyncio, no I/O except loading the scoop demo.
"""

from feedd.motion.delivery import (
    DeliveryGeometry,
    approach_direction,
    approach_pose,
    pose_in_front,
    retreat_pose,
    spoon_pointing,
    stand_off_pose,
    tracking_goal,
)
from feedd.motion.limits import MAX_TOOL_SPEED, SpeedProfile, Workspace
from feedd.motion.motion import (
    ROTATION_LEVER,
    FaceProvider,
    Goal,
    GoalProvider,
    Motion,
    MotionParams,
    MotionResult,
    MotionStep,
    ScheduledGoal,
    fixed_goal,
)
from feedd.motion.planner import GradientPlanner, PlannerParams, PlanStep, Tolerance
from feedd.motion.scoop import (
    DEFAULT_DEMO_PATH,
    PAPER_SPEED_FACTOR,
    ScoopDemo,
    ScoopGoal,
    ScoopPointPolicy,
    ScoopReplay,
    choose_scoop_point,
    load_scoop_demo,
    parse_scoop_demo,
)

__all__ = [
    "DEFAULT_DEMO_PATH",
    "MAX_TOOL_SPEED",
    "PAPER_SPEED_FACTOR",
    "ROTATION_LEVER",
    "DeliveryGeometry",
    "FaceProvider",
    "Goal",
    "GoalProvider",
    "GradientPlanner",
    "Motion",
    "MotionParams",
    "MotionResult",
    "MotionStep",
    "PlanStep",
    "PlannerParams",
    "ScheduledGoal",
    "ScoopDemo",
    "ScoopGoal",
    "ScoopPointPolicy",
    "ScoopReplay",
    "SpeedProfile",
    "Tolerance",
    "Workspace",
    "approach_direction",
    "approach_pose",
    "choose_scoop_point",
    "fixed_goal",
    "load_scoop_demo",
    "parse_scoop_demo",
    "pose_in_front",
    "retreat_pose",
    "spoon_pointing",
    "stand_off_pose",
    "tracking_goal",
]
