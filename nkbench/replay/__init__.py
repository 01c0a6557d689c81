"""Replay engines over a batch of episodes: teacher-forced and closed-loop."""

from nkbench.replay.closed_loop import STOP_POLICIES, ClosedLoopResult, closed_loop
from nkbench.replay.inputs import context_of, goal_positions, sequence_batch
from nkbench.replay.teacher_forced import TeacherForcedResult, teacher_forced

__all__ = [
    "STOP_POLICIES",
    "ClosedLoopResult",
    "TeacherForcedResult",
    "closed_loop",
    "context_of",
    "goal_positions",
    "sequence_batch",
    "teacher_forced",
]
