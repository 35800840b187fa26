# Ball Tossing: pick the ball, walk to the throw line, toss the ball into the bin.
name: ball_tossing
title: Ball Tossing
duration: 70.0
instructions:
  - toss the ball into the bin
  - pick up the orange ball, go to the yellow line and throw it into the bin
  - throw the ball in the blue bin
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: table, object: table, pose: {x: 0.95, y: 0.0, yaw: 0.0}}
  - {name: ball, object: ball, rests_on: table, pose: {x: [-0.19, -0.15], y: [-0.22, -0.14]}}
  - {name: line, object: throw_line, pose: {x: 0.3, y: [1.08, 1.12], yaw: 1.5708}}
  - {name: bin, object: bin, pose: {x: [0.45, 0.55], y: [1.62, 1.68], yaw: 1.5708}}
target: {item: ball, into: bin, line: line}
