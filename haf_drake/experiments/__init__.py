"""Experiment drivers: many rollouts, collection, evaluation, steering, the paper's tables.

Modules:
    report       results as JSON files and readable tables; summary statistics.
    argtypes     the checked option types of the command line and of the drivers.
    executor     one map over rollouts: serial, local processes or Ray.
    rollouts     RolloutConfig and rollout_worker: one episode from a picklable description.
    collect      demonstrations into a LeRobot v3 dataset (resumable).
    evaluate     a policy scored on tasks x seeds (resumable).
    steer_loop   ``haf-drake steer``: HAF-Steer / DSRL / Noise BC trained against the simulator.
    figure7      the paper's Figure 7 grid (steer + evaluate per cell, resumable).
    pushes       the push-recovery study.
    open_loop    open-loop metrics of a policy on held-out demonstrations.

Imports haf_drake.agents and below.
"""
