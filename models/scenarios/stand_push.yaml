name: stand_push
description: Pushes on the pelvis (world-frame force at the base origin) front, back and sideways.
robot: talos
duration: 14.0
settle_s: 1.0
pushes:
  - {t: 2.0, duration: 0.2, force: [80, 0, 0]}     # from behind (pushes forward)
  - {t: 5.0, duration: 0.2, force: [-80, 0, 0]}    # from the front
  - {t: 8.0, duration: 0.2, force: [0, 80, 0]}     # from the right
  - {t: 11.0, duration: 0.2, force: [0, -80, 0]}   # from the left
