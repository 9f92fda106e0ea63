"""Joint names: SMPL's 24 kinematic joints, then 21 vertex-picked extra joints in smplx's order."""

SMPL_JOINT_NAMES = (
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
)

SMPL_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21)

EXTRA_JOINT_NAMES = (
    "nose",
    "right_eye",
    "left_eye",
    "right_ear",
    "left_ear",
    "left_big_toe",
    "left_small_toe",
    "left_heel",
    "right_big_toe",
    "right_small_toe",
    "right_heel",
    "left_thumb",
    "left_index",
    "left_middle",
    "left_ring",
    "left_pinky",
    "right_thumb",
    "right_index",
    "right_middle",
    "right_ring",
    "right_pinky",
)

# Vertex ids of the extra joints on the official SMPL topology (public, smplx's vertex_ids table).
SMPL_EXTRA_JOINT_VERTEX_IDS = (
    332,
    6260,
    2800,
    4071,
    583,
    3216,
    3226,
    3387,
    6617,
    6624,
    6787,
    2746,
    2319,
    2445,
    2556,
    2673,
    6191,
    5782,
    5905,
    6016,
    6133,
)

N_SMPL_JOINTS = len(SMPL_JOINT_NAMES)  # 24: the kinematic tree
JOINT_NAMES_45 = SMPL_JOINT_NAMES + EXTRA_JOINT_NAMES
N_JOINTS_45 = len(JOINT_NAMES_45)
# the sole points among the 45 joints: big toe, small toe and heel of the left, then the right foot
FOOT_IDS = (29, 30, 31, 32, 33, 34)
