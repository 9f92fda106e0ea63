"""Every keypoint table in one place: BlazePose-33 landmarks, OpenPose-18 (COCO) keypoints, and
their maps to each other and to the body model's 45 joints (``body.joints.JOINT_NAMES_45``)."""

from __future__ import annotations

from .body.joints import JOINT_NAMES_45, N_JOINTS_45

__all__ = [
    "BLAZEPOSE33",
    "N_BLAZEPOSE",
    "OPENPOSE18",
    "OPENPOSE18_FROM_45",
    "OPENPOSE18_TO_BLAZEPOSE33",
    "BLAZEPOSE_FROM_OPENPOSE18",
    "BLAZEPOSE_TO_JOINT45",
    "LANDMARK_IDS",
    "JOINT_IDS",
    "JOINT_NAMES_45",
    "N_JOINTS_45",
]

BLAZEPOSE33 = (
    "nose",
    "left_eye_inner",
    "left_eye",
    "left_eye_outer",
    "right_eye_inner",
    "right_eye",
    "right_eye_outer",
    "left_ear",
    "right_ear",
    "mouth_left",
    "mouth_right",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_pinky",
    "right_pinky",
    "left_index",
    "right_index",
    "left_thumb",
    "right_thumb",
    "left_hip",
    "right_hip",
    "left_knee",
    "right_knee",
    "left_ankle",
    "right_ankle",
    "left_heel",
    "right_heel",
    "left_foot_index",
    "right_foot_index",
)
N_BLAZEPOSE = len(BLAZEPOSE33)

OPENPOSE18 = (
    "nose",
    "neck",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "left_shoulder",
    "left_elbow",
    "left_wrist",
    "right_hip",
    "right_knee",
    "right_ankle",
    "left_hip",
    "left_knee",
    "left_ankle",
    "right_eye",
    "left_eye",
    "right_ear",
    "left_ear",
)
# where each OpenPose-18 keypoint comes from among the 45 joints; the neck is the midpoint of
# the shoulders (OpenPose's definition), marked -1
OPENPOSE18_FROM_45 = (24, -1, 17, 19, 21, 16, 18, 20, 2, 5, 8, 1, 4, 7, 25, 26, 27, 28)
# the BlazePose-33 landmark of each OpenPose-18 keypoint (-1: the neck has none)
OPENPOSE18_TO_BLAZEPOSE33 = (0, -1, 12, 14, 16, 11, 13, 15, 24, 26, 28, 23, 25, 27, 5, 2, 8, 7)
# the same map the other way: BlazePose landmark -> OpenPose keypoint, where one exists
BLAZEPOSE_FROM_OPENPOSE18 = {b: o for o, b in enumerate(OPENPOSE18_TO_BLAZEPOSE33) if b >= 0}

# BlazePose's landmarks that have a counterpart among the 45 body-model joints: (landmark, joint)
BLAZEPOSE_TO_JOINT45 = (
    (0, 24),
    (2, 26),
    (5, 25),
    (7, 28),
    (8, 27),
    (11, 16),
    (12, 17),
    (13, 18),
    (14, 19),
    (15, 20),
    (16, 21),
    (17, 39),
    (18, 44),
    (19, 36),
    (20, 41),
    (21, 35),
    (22, 40),
    (23, 1),
    (24, 2),
    (25, 4),
    (26, 5),
    (27, 7),
    (28, 8),
    (29, 31),
    (30, 34),
    (31, 29),
    (32, 32),
)
LANDMARK_IDS = tuple(a for a, _ in BLAZEPOSE_TO_JOINT45)
JOINT_IDS = tuple(b for _, b in BLAZEPOSE_TO_JOINT45)
