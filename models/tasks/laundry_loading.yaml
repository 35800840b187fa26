# Laundry Loading: take the clothes from the basket, walk to the washer, squat, put them in the drum.
name: laundry_loading
title: Laundry Loading
duration: 80.0
instructions:
  - load the clothes into the washing machine
  - take the clothes out of the basket and put them in the washer
  - put the laundry into the drum of the washing machine
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: table, object: table, pose: {x: 0.95, y: 0.0, yaw: 0.0}}
  - {name: basket, object: basket_open, rests_on: table, pose: {x: -0.08, y: [-0.20, -0.16], yaw: 0.0}}
  - {name: clothes, object: clothes, inside_of: basket, pose: {x: [-0.02, 0.02], y: [-0.03, 0.03], yaw: 0.0}}
  - {name: washer, object: washer, pose: {x: [0.55, 0.65], y: [-1.45, -1.35], yaw: -1.5708}}
target: {item: clothes, into: washer, squat: washer}
ood_items:                              # an unseen chair near the path
  - {name: chair, object: chair, pose: {x: 0.95, y: -0.75, yaw: 3.1416}}
