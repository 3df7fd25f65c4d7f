"""Every observation, action, target and info key, defined once.

The env writes these keys, the store records them, the replay buffer's windows and transforms
read them, the model and its loss consume them, and evaluation tallies the info keys: all of
them import the names from here, so a key is renamed in one place. Observations sit under
`OBSERVATION` in a TensorDict; images under ``(OBSERVATION, modality, camera)``.
"""

from __future__ import annotations

OBSERVATION = "observation"
ACTION = "action"  # the keyframe action: per arm TCP position, quaternion, gripper opening

# low-dimensional observations (and dense store arrays)
JOINT_POS = "joint_pos"
JOINT_VEL = "joint_vel"
GRIPPER = "gripper"
TCP_POSE = "tcp_pose"
OBJECT_STATE = "object_state"
GRIPPER_COMMAND = "gripper_command"
# the joints the controller's IK solved for the keyframe being executed (FK of them is the
# commanded pose wherever IK succeeded): the kinematic module's target with commanded labels
JOINT_COMMAND = "joint_command"
TIME = "time"
EPISODE = "episode"  # a store frame's episode index (computed; TorchRL's trajectory key)
KEYFRAME_ENDS = "keyframe_ends"  # a dense trajectory's keyframe boundaries (and the store's)
JOINT_GOALS = "joint_goals"  # a dense trajectory's IK solution per step ([steps, n_joints])

# image modalities: (modality, camera) keys
RGB = "rgb"
DEPTH = "depth"
POINTS = "points"
IMAGE_MODALITIES = (RGB, DEPTH, POINTS)

TEXT_FEATURES = "text_features"  # the instruction's feature

# training windows
HISTORY_IS_PAD = "history_is_pad"
ACTION_IS_PAD = "action_is_pad"
TARGET_JOINT_POS = "target_joint_pos"  # the joint angles of the target keyframes' labels

# the env's info entries per step
SUCCESS = "success"
IK_FAILURE = "ik_failure"
SELF_COLLISION = "self_collision"
TABLE_COLLISION = "table_collision"
EPISODE_SEED = "episode_seed"
EPISODE_ERROR = "episode_error"
IS_INIT = "is_init"  # TorchRL's InitTracker entry: True at an episode's first step
TASK_STAGE = "task_stage"  # the highest stage of a staged benchmark reached (gym-aloha's reward)
PHYSICS_STEPS = "physics_steps"  # MuJoCo steps the keyframe took
ACTION_CLIPPED = "action_clipped"  # the keyframe was clipped to the workspace

# the actor's outputs beside the action
ACTION_CHUNK = "action_chunk"  # the whole predicted keyframe chunk
PREDICTED_JOINT_POS = "predicted_joint_pos"  # the kinematic module's joints for the chunk
GRAPH_NODES = "graph_nodes"  # the robot graph's node features (under observation)

# the policy's low-dimensional state keys; the dense keys a store records every frame
LOW_DIM_KEYS = (JOINT_POS, GRIPPER, TCP_POSE, OBJECT_STATE)
DENSE_OBSERVATION_KEYS = (JOINT_POS, JOINT_VEL, GRIPPER, TCP_POSE, OBJECT_STATE)
