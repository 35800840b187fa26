# Toy Storage: pick a toy from a low table (squat and bend), carry it to the storage box, drop it in.
name: toy_storage
title: Toy Storage
duration: 70.0
instructions:
  - put the toy in the storage box
  - pick up the pink toy and drop it into the box on your right
  - tidy the toy away into the storage box
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: low_table, object: low_table, pose: {x: 0.85, y: 0.0, yaw: 0.0}}
  - {name: toy, object: toy, rests_on: low_table, pose: {x: [-0.16, -0.12], y: [-0.20, -0.10], yaw: [-0.2, 0.2]}}
  - {name: storage, object: storage_box, pose: {x: [0.30, 0.40], y: [-1.30, -1.20], yaw: -1.5708}}
target: {item: toy, into: storage}
ood: {storage: [0.0, -0.30]}
