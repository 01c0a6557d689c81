"""Replay engines over a batch of episodes: teacher-forced and closed-loop."""

from nkbench.replay.closed_loop import STOP_POLICIES, ClosedLoopResult, closed_loop
from nkbench.replay.teacher_forced import (
    TeacherForcedResult,
    context_of,
    sequence_batch,
    teacher_forced,
)

__all__ = [
    "STOP_POLICIES",
    "ClosedLoopResult",
    "TeacherForcedResult",
    "closed_loop",
    "context_of",
    "sequence_batch",
    "teacher_forced",
]
