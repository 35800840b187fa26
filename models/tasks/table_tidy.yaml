# Table Tidy: put the cup and the block from the table into the tray.
name: table_tidy
title: Table Tidy
duration: 70.0
instructions:
  - put the cup and the block into the green tray
  - tidy the table by placing both items in the tray
  - clear the table, put the things into the tray
robot_start: {x: [-0.05, 0.05], y: [-0.05, 0.05], yaw: [-0.08, 0.08]}
items:
  - {name: table, object: table, pose: {x: 0.95, y: 0.0, yaw: 0.0}}
  - {name: tray, object: tray, rests_on: table, pose: {x: -0.05, y: [-0.03, 0.03], yaw: 0.0}}
  - {name: cup, object: cup, rests_on: table, pose: {x: [-0.08, -0.02], y: [0.24, 0.29], yaw: 0.0}}
  - {name: block, object: block, rests_on: table, pose: {x: [-0.08, -0.02], y: [-0.29, -0.24], yaw: [-0.2, 0.2]}}
target: {items: [cup, block], into: tray}
