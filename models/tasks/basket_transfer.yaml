# Basket Transfer: lift a basket by its handle, carry it to the destination table, place it.
name: basket_transfer
title: Basket Transfer
duration: 70.0
instructions:
  - carry the basket to the other table
  - take the basket by its handle and put it on the table on your left
  - bring the basket over to the second table
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: table_a, object: table, pose: {x: 0.95, y: 0.0, yaw: 0.0}}
  - {name: basket, object: basket, rests_on: table_a, pose: {x: [-0.19, -0.15], y: [-0.22, -0.14], yaw: [-0.08, 0.08]}}
  - {name: table_b, object: table, pose: {x: [0.25, 0.35], y: [1.30, 1.40], yaw: 1.5708}}
target: {item: basket, onto: table_b, at: [-0.17, 0.0]}
ood: {table_b: [0.0, 0.30]}
