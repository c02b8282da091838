"""The two calibration set-ups, as the names the solver and the calibration file share.

* ``EYE_TO_HAND``: the camera is fixed in the cell, the gripper holds the board; the solution is
  T_base_cam and T_tool_board.
* ``EYE_IN_HAND``: the camera rides on the wrist, the board lies on the table; the solution is
  T_tool_cam and T_base_board.
"""

EYE_TO_HAND = "eye_to_hand"
EYE_IN_HAND = "eye_in_hand"
MODES = (EYE_TO_HAND, EYE_IN_HAND)
