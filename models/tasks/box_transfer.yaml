# Box Transfer: lift a box by its two side handles, carry it to the other table, put it down.
name: box_transfer
title: Box Transfer
duration: 70.0
instructions:
  - carry the box to the other table
  - pick up the box with both hands and put it on the table on your right
  - move the cardboard box over to the second table
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: table_a, object: table, pose: {x: 0.95, y: 0.0, yaw: 0.0}}
  - {name: box, object: handle_box, rests_on: table_a, pose: {x: [-0.19, -0.15], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}}
  - {name: table_b, object: table, pose: {x: [0.25, 0.35], y: [-1.40, -1.30], yaw: -1.5708}}
target: {item: box, onto: table_b, at: [-0.17, 0.0]}
ood: {table_b: [0.0, -0.30]}          # destination table moved 30 cm beyond its range
