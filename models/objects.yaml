# Scene objects from primitive geometry. Frames: x forward, z up, origin at the bottom centre.
# static: welded furniture (tables, bins, the washer); otherwise a free body held up by contact.
# surface: height of the top a thing rests on (fixtures), used by `rests_on:` in task files.
# Part shapes: box {size: [x, y, z]}, sphere {radius}, cylinder {radius, length} (along z),
# capsule {radius, length}. pose: [x, y, z] or [x, y, z, roll, pitch, yaw] in the object frame.
# chain: a row of `links` capsules (each `mass`) joined by damped universal joints (bending, no twist): cloth-like.

table:
  static: true
  surface: 0.70
  parts:
    - {shape: box, size: [0.60, 0.80, 0.04], pose: [0, 0, 0.68], color: [0.55, 0.38, 0.22, 1]}
    - {shape: box, size: [0.04, 0.04, 0.66], pose: [0.26, 0.36, 0.33], color: [0.4, 0.28, 0.16, 1]}
    - {shape: box, size: [0.04, 0.04, 0.66], pose: [-0.26, 0.36, 0.33], color: [0.4, 0.28, 0.16, 1]}
    - {shape: box, size: [0.04, 0.04, 0.66], pose: [0.26, -0.36, 0.33], color: [0.4, 0.28, 0.16, 1]}
    - {shape: box, size: [0.04, 0.04, 0.66], pose: [-0.26, -0.36, 0.33], color: [0.4, 0.28, 0.16, 1]}

low_table:            # toys sit low: the robot squats and bends to reach them
  static: true
  surface: 0.50
  parts:
    - {shape: box, size: [0.50, 0.60, 0.04], pose: [0, 0, 0.48], color: [0.35, 0.55, 0.75, 1]}
    - {shape: box, size: [0.44, 0.54, 0.46], pose: [0, 0, 0.23], color: [0.30, 0.45, 0.62, 1]}

storage_box:          # an open box on a stand, toys are dropped into it
  static: true
  surface: 0.42
  parts:
    - {shape: box, size: [0.40, 0.40, 0.42], pose: [0, 0, 0.21], color: [0.5, 0.5, 0.5, 1]}
    - {shape: box, size: [0.40, 0.02, 0.18], pose: [0, 0.19, 0.51], color: [0.85, 0.65, 0.2, 1]}
    - {shape: box, size: [0.40, 0.02, 0.18], pose: [0, -0.19, 0.51], color: [0.85, 0.65, 0.2, 1]}
    - {shape: box, size: [0.02, 0.36, 0.18], pose: [0.19, 0, 0.51], color: [0.85, 0.65, 0.2, 1]}
    - {shape: box, size: [0.02, 0.36, 0.18], pose: [-0.19, 0, 0.51], color: [0.85, 0.65, 0.2, 1]}
  inside: {size: [0.36, 0.36], floor: 0.42, rim: 0.60}

tray:                 # a container on a table top (Table Tidy)
  static: true
  surface: 0.01
  parts:
    - {shape: box, size: [0.24, 0.30, 0.01], pose: [0, 0, 0.005], color: [0.2, 0.6, 0.3, 1]}
    - {shape: box, size: [0.24, 0.01, 0.07], pose: [0, 0.145, 0.045], color: [0.2, 0.6, 0.3, 1]}
    - {shape: box, size: [0.24, 0.01, 0.07], pose: [0, -0.145, 0.045], color: [0.2, 0.6, 0.3, 1]}
    - {shape: box, size: [0.01, 0.28, 0.07], pose: [0.115, 0, 0.045], color: [0.2, 0.6, 0.3, 1]}
    - {shape: box, size: [0.01, 0.28, 0.07], pose: [-0.115, 0, 0.045], color: [0.2, 0.6, 0.3, 1]}
  inside: {size: [0.22, 0.28], floor: 0.01, rim: 0.08}

bin:                  # Ball Tossing target, on the floor
  static: true
  surface: 0.0
  parts:
    - {shape: box, size: [0.50, 0.50, 0.02], pose: [0, 0, 0.01], color: [0.3, 0.3, 0.35, 1]}
    - {shape: box, size: [0.50, 0.02, 0.30], pose: [0, 0.24, 0.15], color: [0.2, 0.5, 0.8, 1]}
    - {shape: box, size: [0.50, 0.02, 0.30], pose: [0, -0.24, 0.15], color: [0.2, 0.5, 0.8, 1]}
    - {shape: box, size: [0.02, 0.46, 0.30], pose: [0.24, 0, 0.15], color: [0.2, 0.5, 0.8, 1]}
    - {shape: box, size: [0.02, 0.46, 0.30], pose: [-0.24, 0, 0.15], color: [0.2, 0.5, 0.8, 1]}
  inside: {size: [0.46, 0.46], floor: 0.02, rim: 0.30}

throw_line:           # a painted line on the floor (visual only)
  static: true
  surface: 0.0
  parts:
    - {shape: box, size: [0.03, 1.20, 0.002], pose: [0, 0, 0.001], color: [0.95, 0.9, 0.1, 1], collision: false}

washer:               # a front-loading washing machine: reaching into the drum needs a squat
  static: true
  surface: 0.86
  parts:
    - {shape: box, size: [0.55, 0.60, 0.55], pose: [0, 0, 0.275], color: [0.92, 0.92, 0.95, 1]}  # plinth
    - {shape: box, size: [0.55, 0.60, 0.06], pose: [0, 0, 0.83], color: [0.92, 0.92, 0.95, 1]}   # lid
    - {shape: box, size: [0.55, 0.14, 0.25], pose: [0, 0.23, 0.675], color: [0.92, 0.92, 0.95, 1]}
    - {shape: box, size: [0.55, 0.14, 0.25], pose: [0, -0.23, 0.675], color: [0.92, 0.92, 0.95, 1]}
    - {shape: box, size: [0.02, 0.32, 0.25], pose: [0.265, 0, 0.675], color: [0.3, 0.3, 0.35, 1]}  # drum back
  inside: {size: [0.50, 0.32], floor: 0.55, rim: 0.80, opening: -0.275}   # opening: front face x

basket_open:          # a laundry basket on a stand (Clothes Retrieval)
  static: true
  surface: 0.01
  parts:
    - {shape: box, size: [0.40, 0.34, 0.01], pose: [0, 0, 0.005], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.40, 0.01, 0.14], pose: [0, 0.165, 0.07], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.40, 0.01, 0.14], pose: [0, -0.165, 0.07], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.01, 0.32, 0.14], pose: [0.195, 0, 0.07], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.01, 0.32, 0.14], pose: [-0.195, 0, 0.07], color: [0.8, 0.7, 0.45, 1]}
  inside: {size: [0.38, 0.32], floor: 0.01, rim: 0.14}

chair:                # the out-of-distribution obstacle of Laundry Loading
  static: true
  surface: 0.45
  parts:
    - {shape: box, size: [0.42, 0.42, 0.04], pose: [0, 0, 0.45], color: [0.6, 0.2, 0.2, 1]}
    - {shape: box, size: [0.04, 0.42, 0.45], pose: [-0.19, 0, 0.70], color: [0.6, 0.2, 0.2, 1]}
    - {shape: box, size: [0.36, 0.36, 0.43], pose: [0, 0, 0.215], color: [0.5, 0.15, 0.15, 1]}

handle_box:           # a box carried with two hands by its side handles
  mass: 0.8
  parts:
    - {shape: box, size: [0.22, 0.26, 0.14], pose: [0, 0, 0.07], color: [0.75, 0.55, 0.3, 1]}
    - {shape: box, size: [0.12, 0.025, 0.045], pose: [0, 0.165, 0.17], color: [0.2, 0.2, 0.2, 1]}   # left handle (a strap: forgiving in height)
    - {shape: box, size: [0.02, 0.04, 0.04], pose: [0.05, 0.145, 0.145], color: [0.2, 0.2, 0.2, 1]}
    - {shape: box, size: [0.02, 0.04, 0.04], pose: [-0.05, 0.145, 0.145], color: [0.2, 0.2, 0.2, 1]}
    - {shape: box, size: [0.12, 0.025, 0.045], pose: [0, -0.165, 0.17], color: [0.2, 0.2, 0.2, 1]}  # right handle
    - {shape: box, size: [0.02, 0.04, 0.04], pose: [0.05, -0.145, 0.145], color: [0.2, 0.2, 0.2, 1]}
    - {shape: box, size: [0.02, 0.04, 0.04], pose: [-0.05, -0.145, 0.145], color: [0.2, 0.2, 0.2, 1]}
  grasp: {left: [0, 0.165, 0.17], right: [0, -0.165, 0.17]}

basket:               # an open basket with a handle bar running front to back
  mass: 0.5
  parts:
    - {shape: box, size: [0.26, 0.20, 0.01], pose: [0, 0, 0.005], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.26, 0.01, 0.10], pose: [0, 0.095, 0.05], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.26, 0.01, 0.10], pose: [0, -0.095, 0.05], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.01, 0.18, 0.10], pose: [0.125, 0, 0.05], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.01, 0.18, 0.10], pose: [-0.125, 0, 0.05], color: [0.8, 0.7, 0.45, 1]}
    - {shape: box, size: [0.02, 0.025, 0.12], pose: [0.09, 0, 0.16], color: [0.35, 0.25, 0.15, 1]}   # handle posts
    - {shape: box, size: [0.02, 0.025, 0.12], pose: [-0.09, 0, 0.16], color: [0.35, 0.25, 0.15, 1]}
    - {shape: box, size: [0.20, 0.025, 0.05], pose: [0, 0, 0.23], color: [0.35, 0.25, 0.15, 1]}     # handle (a strap)
  grasp: {right: [0, 0, 0.23]}

toy:                  # a small plush-like block
  mass: 0.12
  parts:
    - {shape: box, size: [0.05, 0.05, 0.06], pose: [0, 0, 0.03], color: [0.95, 0.3, 0.5, 1]}
  grasp: {any: [0, 0, 0.035]}

cup:                  # Table Tidy items
  mass: 0.10
  parts:
    - {shape: cylinder, radius: 0.025, length: 0.09, pose: [0, 0, 0.045], color: [0.2, 0.4, 0.9, 1]}
  grasp: {any: [0, 0, 0.05]}

block:
  mass: 0.10
  parts:
    - {shape: box, size: [0.045, 0.045, 0.08], pose: [0, 0, 0.04], color: [0.95, 0.75, 0.1, 1]}
  grasp: {any: [0, 0, 0.045]}

ball:                 # wide enough to seat between the gripper's two-finger side (5 cm apart)
  mass: 0.08
  parts:
    - {shape: sphere, radius: 0.036, pose: [0, 0, 0.036], color: [0.9, 0.4, 0.1, 1]}
  grasp: {any: [0, 0, 0.036]}

clothes:              # a light non-rigid piece: capsules joined by damped universal joints
  chain:
    links: 4
    radius: 0.022
    length: 0.04        # capsule cylinder length; links touch end to end along x
    mass: 0.03          # per link
    damping: 0.002      # N m s / rad per axis of each joint
    color: [0.3, 0.7, 0.9, 1]
  grasp: {any: [0, 0, 0]}       # a link's centre (chains are grasped by a link)
