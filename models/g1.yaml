# Robot spec for Unitree G1 29-DoF with Dex3-1 hands (g1_29dof_with_hand_rev_1_0.urdf from
# example-robot-data, BSD-3-Clause). The command contract is Talos's (DESIGN.md): groups in the
# order move | head | waist | manip; joint channels are absolute joint targets (rad), limited to
# the URDF's limits unless they say otherwise. G1 has no neck: its head group is empty and the
# camera is fixed on the head link.
name: g1
urdf: g1_description/urdf/g1_29dof_with_hand_rev_1_0.urdf   # relative to example-robot-data's robots/
base_body: pelvis
torso_body: torso_link
head_body: head_link
# Frames the URDF lacks (massless links on fixed joints, added by urdf_prep).
frames:
  left_sole_link: {parent: left_ankle_roll_link, xyz: [0.035, 0.0, -0.035]}    # the plane of Unitree's foot spheres
  right_sole_link: {parent: right_ankle_roll_link, xyz: [0.035, 0.0, -0.035]}
  # The URDF's d435_link position in head_link, but pitched 0.6 rad (34 deg) down instead of the
  # real D435's 0.8308 rad (47.6 deg): with a 58 deg vertical field of view the real pitch puts
  # the top of the image 18.6 deg below the horizon, so a 0.70 m table top is out of view beyond
  # 1.6 m and, with no neck, nothing can look up. At 0.6 rad the image spans 5 to 63 deg below
  # the horizon: a table top stays in view from about 0.3 m to several metres.
  head_camera_link: {parent: head_link, xyz: [0.05366, 0.01753, 0.47387], rpy: [0.0, 0.6, 0.0]}
  head_camera_optical_frame: {parent: head_camera_link, rpy: [-1.5707963267948966, 0.0, -1.5707963267948966]}
  # The grippers' convention (controllers/arm_ik.py): fingers along -z, closing along y.
  left_grasp_frame: {parent: left_hand_palm_link, rpy: [0.0, -1.5707963267948966, 0.0]}
  right_grasp_frame: {parent: right_hand_palm_link, rpy: [0.0, -1.5707963267948966, 0.0]}
camera:
  frame: head_camera_optical_frame               # X right, Y down, Z forward
  width: 128
  height: 96
  fov_y_deg: 58.0
feet:
  left: {body: left_ankle_roll_link, sole_frame: left_sole_link}
  right: {body: right_ankle_roll_link, sole_frame: right_sole_link}
foot_half_size: [0.085, 0.03]                    # Unitree's contact rectangle (m), around the sole frame
foot_contact_radius: 0.005                       # corner spheres land on Unitree's foot spheres
hands:
  left: left_hand_palm_link
  right: right_hand_palm_link
# One grip channel per hand drives index_0; the other six finger joints follow it (synergy:
# follower -> multiple of the driver's angle; thumb_0 held at 0). effort: the driver moves the
# whole hand (the URDF gives each finger joint 1.4 N m). pad: one box per fingertip link, at its
# centre of mass; index_1 and middle_1 are long along x, thumb_2 along y, so the pad is square
# across x and y and covers the middle of each phalanx.
grippers:
  left:
    joint: left_hand_index_0_joint
    open: 0.0
    closed: -1.0
    synergy: {left_hand_index_1_joint: 1.2, left_hand_middle_0_joint: 1.0, left_hand_middle_1_joint: 1.2,
              left_hand_thumb_0_joint: 0.0, left_hand_thumb_1_joint: -0.6, left_hand_thumb_2_joint: -1.0}
    fingers: [left_hand_index_1_link, left_hand_middle_1_link, left_hand_thumb_2_link]
    pad: [0.03, 0.03, 0.024]
    frame: left_grasp_frame
    grasp_point: [0.0, -0.07, -0.10]              # where the closed tips meet: palm (0.10, -0.07, 0)
    effort: 6.0
  right:
    joint: right_hand_index_0_joint
    open: 0.0
    closed: 1.0
    synergy: {right_hand_index_1_joint: 1.2, right_hand_middle_0_joint: 1.0, right_hand_middle_1_joint: 1.2,
              right_hand_thumb_0_joint: 0.0, right_hand_thumb_1_joint: -0.6, right_hand_thumb_2_joint: -1.0}
    fingers: [right_hand_index_1_link, right_hand_middle_1_link, right_hand_thumb_2_link]
    pad: [0.03, 0.03, 0.024]
    frame: right_grasp_frame
    grasp_point: [0.0, 0.07, -0.10]
    effort: 6.0
friction: 0.4                                     # used by the controller's pyramids
max_normal_force: 700.0                           # G1 weighs 337 N
min_normal_force: 5.0
nominal_posture:                                  # knees bent (pelvis 0.76 m above the soles); every commanded joint listed
  left_hip_pitch_joint: -0.3
  left_hip_roll_joint: 0.0
  left_hip_yaw_joint: 0.0
  left_knee_joint: 0.6
  left_ankle_pitch_joint: -0.3
  left_ankle_roll_joint: 0.0
  right_hip_pitch_joint: -0.3
  right_hip_roll_joint: 0.0
  right_hip_yaw_joint: 0.0
  right_knee_joint: 0.6
  right_ankle_pitch_joint: -0.3
  right_ankle_roll_joint: 0.0
  waist_yaw_joint: 0.0
  waist_roll_joint: 0.0
  waist_pitch_joint: 0.0
  left_shoulder_pitch_joint: 0.0
  left_shoulder_roll_joint: 0.2
  left_shoulder_yaw_joint: 0.0
  left_elbow_joint: 0.9
  left_wrist_roll_joint: 0.0
  left_wrist_pitch_joint: 0.0
  left_wrist_yaw_joint: 0.0
  left_hand_index_0_joint: 0.0
  right_shoulder_pitch_joint: 0.0
  right_shoulder_roll_joint: -0.2
  right_shoulder_yaw_joint: 0.0
  right_elbow_joint: 0.9
  right_wrist_roll_joint: 0.0
  right_wrist_pitch_joint: 0.0
  right_wrist_yaw_joint: 0.0
  right_hand_index_0_joint: 0.0
torque_limit_scale: 1.0                           # applied to the URDF effort limits
commands:
  move:
    - {name: vx, min: -0.15, max: 0.3}            # m/s, heading frame
    - {name: vy, min: -0.1, max: 0.1}
    - {name: yaw_rate, min: -0.4, max: 0.4}       # rad/s
    - {name: pelvis_height, min: -0.10, max: 0.0}   # m, offset from the nominal pelvis height (legs at full reach above it)
    - {name: walk, min: 0.0, max: 1.0}            # skill mode: < 0.5 stand, >= 0.5 walk
  head: []                                        # no neck
  waist:
    - {name: yaw, joint: waist_yaw_joint, min: -1.0, max: 1.0}
    - {name: roll, joint: waist_roll_joint, min: -0.25, max: 0.25}
    - {name: pitch, joint: waist_pitch_joint, min: -0.25, max: 0.45}
  manip:                                          # Talos's channel names, so experts and scenarios index both
    - {name: left_1, joint: left_shoulder_pitch_joint, min: -1.57, max: 0.52}
    - {name: left_2, joint: left_shoulder_roll_joint, min: 0.0}
    - {name: left_3, joint: left_shoulder_yaw_joint}
    - {name: left_4, joint: left_elbow_joint}
    - {name: left_5, joint: left_wrist_roll_joint}
    - {name: left_6, joint: left_wrist_pitch_joint}
    - {name: left_7, joint: left_wrist_yaw_joint}
    - {name: left_gripper, gripper: left, min: 0.0, max: 1.0}    # opening: 0 closed, 1 open
    - {name: right_1, joint: right_shoulder_pitch_joint, min: -1.57, max: 0.52}
    - {name: right_2, joint: right_shoulder_roll_joint, max: 0.0}
    - {name: right_3, joint: right_shoulder_yaw_joint}
    - {name: right_4, joint: right_elbow_joint}
    - {name: right_5, joint: right_wrist_roll_joint}
    - {name: right_6, joint: right_wrist_pitch_joint}
    - {name: right_7, joint: right_wrist_yaw_joint}
    - {name: right_gripper, gripper: right, min: 0.0, max: 1.0}
