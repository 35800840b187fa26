# Robot spec for PAL Talos (talos_reduced.urdf from example-robot-data).
# The command contract (DESIGN.md): one flat vector per 20 Hz tick, groups in the
# order move | head | waist | manip. Joint channels are absolute joint targets (rad);
# a channel without explicit limits takes its joint's URDF limits.
name: talos
urdf: talos_data/robots/talos_reduced.urdf     # relative to example-robot-data's robots/
base_body: base_link
torso_body: torso_2_link
head_body: head_2_link
camera:
  frame: rgbd_rgb_optical_frame                  # X right, Y down, Z forward
  width: 128
  height: 96
  fov_y_deg: 58.0
feet:
  left: {body: leg_left_6_link, sole_frame: left_sole_link}
  right: {body: leg_right_6_link, sole_frame: right_sole_link}
foot_half_size: [0.10, 0.065]                    # sole rectangle half sizes (m), around the sole frame
foot_contact_radius: 0.005                       # corner spheres in the simulator
hands:
  left: wrist_left_ft_tool_link
  right: wrist_right_ft_tool_link
grippers:                                         # effort: the URDF's 1 N m cannot hold a swinging 0.5 kg basket
  left: {joint: gripper_left_joint, open: 0.0, closed: -1.0, fingers: [gripper_left_fingertip_1_link, gripper_left_fingertip_2_link, gripper_left_fingertip_3_link],
          frame: gripper_left_base_link, grasp_point: [0.0, 0.0, -0.13], effort: 3.0}
  right: {joint: gripper_right_joint, open: 0.0, closed: -1.0, fingers: [gripper_right_fingertip_1_link, gripper_right_fingertip_2_link, gripper_right_fingertip_3_link],
          frame: gripper_right_base_link, grasp_point: [0.0, 0.0, -0.13], effort: 3.0}
friction: 0.4                                     # used by the controller's pyramids
max_normal_force: 1500.0
min_normal_force: 5.0
nominal_posture:                                  # SRDF half_sitting
  leg_left_1_joint: 0.0
  leg_left_2_joint: 0.0
  leg_left_3_joint: -0.411354
  leg_left_4_joint: 0.859395
  leg_left_5_joint: -0.448041
  leg_left_6_joint: -0.001708
  leg_right_1_joint: 0.0
  leg_right_2_joint: 0.0
  leg_right_3_joint: -0.411354
  leg_right_4_joint: 0.859395
  leg_right_5_joint: -0.448041
  leg_right_6_joint: -0.001708
  torso_1_joint: 0.0
  torso_2_joint: 0.006761
  arm_left_1_joint: 0.25847
  arm_left_2_joint: 0.173046
  arm_left_3_joint: -0.0002
  arm_left_4_joint: -0.525366
  arm_left_5_joint: 0.0
  arm_left_6_joint: 0.0
  arm_left_7_joint: 0.1
  gripper_left_joint: 0.0
  arm_right_1_joint: -0.25847
  arm_right_2_joint: -0.173046
  arm_right_3_joint: 0.0002
  arm_right_4_joint: -0.525366
  arm_right_5_joint: 0.0
  arm_right_6_joint: 0.0
  arm_right_7_joint: 0.1
  gripper_right_joint: 0.0
  head_1_joint: 0.0
  head_2_joint: 0.0
torque_limit_scale: 1.0                           # applied to the URDF effort limits
commands:
  move:
    - {name: vx, min: -0.2, max: 0.35}            # m/s, heading frame (the gait's step limits)
    - {name: vy, min: -0.12, max: 0.12}
    - {name: yaw_rate, min: -0.4, max: 0.4}       # rad/s
    - {name: pelvis_height, min: -0.15, max: 0.02}  # m, offset from the nominal pelvis height
    - {name: walk, min: 0.0, max: 1.0}            # skill mode: < 0.5 stand, >= 0.5 walk
  head:
    - {name: pan, joint: head_2_joint}
    - {name: tilt, joint: head_1_joint}
  waist:
    - {name: yaw, joint: torso_1_joint}
    - {name: pitch, joint: torso_2_joint, max: 0.45}   # forward bends beyond this exceed torso_2's torque limit with the arms out
  manip:
    - {name: left_1, joint: arm_left_1_joint}
    - {name: left_2, joint: arm_left_2_joint}
    - {name: left_3, joint: arm_left_3_joint}
    - {name: left_4, joint: arm_left_4_joint}
    - {name: left_5, joint: arm_left_5_joint}
    - {name: left_6, joint: arm_left_6_joint}
    - {name: left_7, joint: arm_left_7_joint}
    - {name: left_gripper, gripper: left, min: 0.0, max: 1.0}    # opening: 0 closed, 1 open
    - {name: right_1, joint: arm_right_1_joint}
    - {name: right_2, joint: arm_right_2_joint}
    - {name: right_3, joint: arm_right_3_joint}
    - {name: right_4, joint: arm_right_4_joint}
    - {name: right_5, joint: arm_right_5_joint}
    - {name: right_6, joint: arm_right_6_joint}
    - {name: right_7, joint: arm_right_7_joint}
    - {name: right_gripper, gripper: right, min: 0.0, max: 1.0}
