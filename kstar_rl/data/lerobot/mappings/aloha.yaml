# LeRobot's ALOHA datasets (lerobot/aloha_sim_*, gym-aloha's layout): observation.state and
# action hold, per arm, six joints then a gripper normalised to 0 (closed) ... 1 (open).
robot: aloha
joint_pos: {column: observation.state, indices: [0, 1, 2, 3, 4, 5, 7, 8, 9, 10, 11, 12]}
gripper: {column: observation.state, indices: [6, 13]}
gripper_range: [0.0, 1.0]
gripper_command: {column: action, indices: [6, 13]}
joint_vel: null
images: {top: observation.images.top}
image_size: null
task: aloha
