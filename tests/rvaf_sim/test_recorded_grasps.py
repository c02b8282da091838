"""A recorded demonstration shows what its actions did: the frame stored after a keyframe that
closes the gripper shows the fingers settled (as they are when the arm next stops), as the
policy's own observation after executing the same action does (``Simulation.execute`` holds
the arm until the fingers settle)."""

from __future__ import annotations

import pytest

from rvaf_sim.recording import record_demonstration
from rvaf_sim.tasks.registry import task_names

SETTLED = 0.003  # metres: the opening then and at the next keyframe, held closed


@pytest.mark.slow
@pytest.mark.parametrize("task", task_names())
def test_the_frame_after_a_close_shows_the_fingers_settled(task: str) -> None:
    demo = record_demonstration(task, 0)
    actions = demo.keyframe_actions
    before = [True, *(a.gripper_open for a in actions[:-1])]  # every episode starts open
    for k, action in enumerate(actions[:-1]):
        if not before[k] or action.gripper_open or actions[k + 1].gripper_open:
            continue  # not a close, or the next keyframe opens again
        # frames[k + 1] is keyframe k's frame (frames[0] is the first recorded frame)
        now, later = demo.frames[k + 1].gripper_opening, demo.frames[k + 2].gripper_opening
        assert abs(now - later) < SETTLED, (
            f"{task}: after keyframe {k} closes the gripper the stored frame shows the fingers "
            f"{now * 1000:.1f} mm apart, {later * 1000:.1f} mm at the next keyframe"
        )
