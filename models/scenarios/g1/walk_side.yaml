name: walk_side
description: Side-step to the left at 0.12 m/s for 10 s, stop, stand still for 5 s.
robot: g1
duration: 19.0
settle_s: 2.0
commands:
  - {channel: move.walk, kind: step, t: 1.0, value: 1.0}
  - {channel: move.vy, kind: step, t: 1.0, value: 0.12}
  - {channel: move.vy, kind: step, t: 11.0, value: 0.0}
  - {channel: move.walk, kind: step, t: 11.0, value: 0.0}
