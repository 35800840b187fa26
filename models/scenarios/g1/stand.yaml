name: stand
description: Hold the nominal half-sitting posture, balanced by the whole-body QP.
robot: g1
duration: 20.0
settle_s: 1.0
