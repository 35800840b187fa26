name: upper_body
description: Steps and sinusoids on the three-axis waist, both arms and hands, and a 10 cm squat, standing (G1 has no neck).
robot: g1
duration: 16.0
settle_s: 1.0
commands:
  # waist: yaw, roll and pitch steps, then a yaw sinusoid
  - {channel: waist.yaw, kind: step, t: 1.5, value: 0.4}
  - {channel: waist.roll, kind: step, t: 1.5, value: 0.1}
  - {channel: waist.pitch, kind: step, t: 1.5, value: 0.25}
  - {channel: waist.yaw, kind: step, t: 4.0, value: 0.0}
  - {channel: waist.roll, kind: step, t: 4.0, value: 0.0}
  - {channel: waist.pitch, kind: step, t: 4.0, value: 0.0}
  - {channel: waist.yaw, kind: sine, t: 10.0, until: 15.0, amplitude: 0.3, frequency: 0.2}
  # arms: both shoulders forward and out, elbows opened, then back to nominal; a sinusoid on the elbow
  - {channel: manip.left_1, kind: step, t: 2.0, value: -0.5}
  - {channel: manip.left_2, kind: step, t: 2.0, value: 0.4}
  - {channel: manip.left_4, kind: step, t: 2.0, value: 0.3}
  - {channel: manip.right_1, kind: step, t: 2.0, value: -0.5}
  - {channel: manip.right_2, kind: step, t: 2.0, value: -0.4}
  - {channel: manip.right_4, kind: step, t: 2.0, value: 0.3}
  - {channel: manip.left_1, kind: step, t: 5.0, value: 0.0}
  - {channel: manip.left_2, kind: step, t: 5.0, value: 0.2}
  - {channel: manip.left_4, kind: step, t: 5.0, value: 0.9}
  - {channel: manip.right_1, kind: step, t: 5.0, value: 0.0}
  - {channel: manip.right_2, kind: step, t: 5.0, value: -0.2}
  - {channel: manip.right_4, kind: step, t: 5.0, value: 0.9}
  - {channel: manip.left_4, kind: sine, t: 10.0, until: 14.0, amplitude: 0.3, frequency: 0.25}
  - {channel: manip.right_4, kind: sine, t: 10.0, until: 14.0, amplitude: 0.3, frequency: 0.25}
  # hands: open, then close
  - {channel: manip.left_gripper, kind: step, t: 2.0, value: 1.0}
  - {channel: manip.right_gripper, kind: step, t: 2.0, value: 1.0}
  - {channel: manip.left_gripper, kind: step, t: 5.0, value: 0.0}
  - {channel: manip.right_gripper, kind: step, t: 5.0, value: 0.0}
  # squat 10 cm and back up
  - {channel: move.pelvis_height, kind: ramp, t: 6.0, until: 7.0, value: -0.10}
  - {channel: move.pelvis_height, kind: ramp, t: 8.0, until: 9.0, value: 0.0}
