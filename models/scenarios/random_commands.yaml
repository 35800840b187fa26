name: random_commands
description: Seeded random piecewise-constant commands of all groups (move, head, waist, arms, grippers) within the spec's limits.
robot: talos
duration: 60.0
settle_s: 2.0
random:
  start: 1.0
  hold: [2.0, 5.0]
  walk_probability: 0.7
  groups: [move, head, waist, manip]
  range_scale: 1.0
