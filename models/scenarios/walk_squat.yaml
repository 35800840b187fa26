name: walk_squat
description: Lower the pelvis by 5 cm, walk forward at 0.2 m/s for 8 s that low, stop, stand up.
robot: talos
duration: 17.0
settle_s: 2.0
commands:
  - {channel: move.pelvis_height, kind: ramp, t: 0.5, until: 1.5, value: -0.05}
  - {channel: move.walk, kind: step, t: 2.0, value: 1.0}
  - {channel: move.vx, kind: step, t: 2.0, value: 0.2}
  - {channel: move.vx, kind: step, t: 10.0, value: 0.0}
  - {channel: move.walk, kind: step, t: 10.0, value: 0.0}
  - {channel: move.pelvis_height, kind: ramp, t: 12.0, until: 13.0, value: 0.0}
