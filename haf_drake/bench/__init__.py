"""Benchmarks of the hot paths (``haf-drake bench``), each against a baseline measured in the same run.

Modules:
    control      whole-body controller tick, QP solvers, simulation rate, locomotion MPC.
    policy       VLA inference latency and steering timings at the robot's shapes.

Imports haf_drake.experiments (its reports) and below.
"""
