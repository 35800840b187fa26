name: random_commands
description: Seeded random piecewise-constant commands of all groups (move, waist, arms, hands; G1 has no head) within the spec's limits.
robot: g1
duration: 60.0
settle_s: 2.0
random:
  start: 1.0
  hold: [2.0, 5.0]
  walk_probability: 0.7
  groups: [move, waist, manip]
  range_scale: 1.0
