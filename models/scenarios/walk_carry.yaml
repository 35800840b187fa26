name: walk_carry
description: Hold both arms forward (as if carrying a box) and walk forward at 0.25 m/s for 8 s.
robot: talos
duration: 17.0
settle_s: 2.0
commands:
  - {channel: manip.left_1, kind: ramp, t: 0.5, until: 2.0, value: -0.6}
  - {channel: manip.left_2, kind: ramp, t: 0.5, until: 2.0, value: 0.25}
  - {channel: manip.left_4, kind: ramp, t: 0.5, until: 2.0, value: -0.8}
  - {channel: manip.right_1, kind: ramp, t: 0.5, until: 2.0, value: 0.6}
  - {channel: manip.right_2, kind: ramp, t: 0.5, until: 2.0, value: -0.25}
  - {channel: manip.right_4, kind: ramp, t: 0.5, until: 2.0, value: -0.8}
  - {channel: manip.left_gripper, kind: step, t: 0.5, value: 0.0}
  - {channel: manip.right_gripper, kind: step, t: 0.5, value: 0.0}
  - {channel: move.walk, kind: step, t: 3.0, value: 1.0}
  - {channel: move.vx, kind: step, t: 3.0, value: 0.25}
  - {channel: move.vx, kind: step, t: 11.0, value: 0.0}
  - {channel: move.walk, kind: step, t: 11.0, value: 0.0}
