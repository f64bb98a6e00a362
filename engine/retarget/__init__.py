"""Retargeting: human hand keypoints → XHand reference joint trajectory q_ref (mink IK).

See docs/retarget.md. ``retarget_hand`` does one hand; ``run_retarget`` one episode folder.
"""

from .retarget import (HandModel, RetargetError, RetargetResult, build_hand_model,
                       calibrate_scale, fill_gaps, retarget_hand, rotation_angle,
                       self_collision_pairs)

__all__ = ["HandModel", "RetargetError", "RetargetResult", "build_hand_model",
           "calibrate_scale", "fill_gaps", "retarget_hand", "rotation_angle",
           "self_collision_pairs"]
