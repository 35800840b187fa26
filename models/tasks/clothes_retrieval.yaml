# Clothes Retrieval: squat at the washer, pull the clothes out of the drum, put them in the basket.
name: clothes_retrieval
title: Clothes Retrieval
duration: 80.0
instructions:
  - take the clothes out of the washing machine and put them in the basket
  - unload the washer into the basket
  - get the laundry out of the drum and into the basket
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: washer, object: washer, pose: {x: 1.00, y: 0.0, yaw: 0.0}}
  - {name: clothes, object: clothes, inside_of: washer, pose: {x: [0.0, 0.04], y: [-0.06, 0.06], yaw: 0.0}}
  - {name: basket_stand, object: low_table, pose: {x: [0.25, 0.35], y: [-1.20, -1.10], yaw: -1.5708}}
  - {name: basket, object: basket_open, rests_on: basket_stand, pose: {x: 0.0, y: 0.0, yaw: 0.0}}
target: {item: clothes, into: basket, squat: washer}
ood: {robot_start: [-0.20, 0.0]}        # starts 20 cm further back
