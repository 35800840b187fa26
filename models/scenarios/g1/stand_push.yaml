name: stand_push
description: Talos's pushes scaled to G1's mass (80 N x 34.4 / 90.3 kg = 30 N, 0.2 s) at the base origin, front, back and sideways.
robot: g1
duration: 14.0
settle_s: 1.0
pushes:
  - {t: 2.0, duration: 0.2, force: [30, 0, 0]}     # from behind (pushes forward)
  - {t: 5.0, duration: 0.2, force: [-30, 0, 0]}    # from the front
  - {t: 8.0, duration: 0.2, force: [0, 30, 0]}     # from the right
  - {t: 11.0, duration: 0.2, force: [0, -30, 0]}   # from the left
