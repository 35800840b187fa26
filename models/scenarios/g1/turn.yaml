name: turn
description: Turn 90 degrees in place (0.25 rad/s for 2 pi / 0.25 / 4 s), stop, stand still for 5 s.
robot: g1
duration: 16.0
settle_s: 2.0
commands:
  - {channel: move.walk, kind: step, t: 1.0, value: 1.0}
  - {channel: move.yaw_rate, kind: step, t: 1.0, value: 0.25}
  - {channel: move.yaw_rate, kind: step, t: 7.2832, value: 0.0}    # 0.25 rad/s x 6.2832 s = pi/2
  - {channel: move.walk, kind: step, t: 7.2832, value: 0.0}
