name: walk_forward
description: Walk forward at 0.3 m/s for 12 s, stop, stand still for 5 s.
robot: g1
duration: 20.5
settle_s: 2.0
commands:
  - {channel: move.walk, kind: step, t: 1.0, value: 1.0}
  - {channel: move.vx, kind: step, t: 1.0, value: 0.3}
  - {channel: move.vx, kind: step, t: 13.0, value: 0.0}
  - {channel: move.walk, kind: step, t: 13.0, value: 0.0}
