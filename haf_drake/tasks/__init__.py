"""The household tasks on top of the simulated robot: scenes, task specs, scoring, rollouts.

Modules:
    scene        primitive-geometry objects of models/objects.yaml added to the plant.
    specs        the seven tasks: layouts, instructions, randomization, the milestone Scorer.
    observation  ``observation.state`` (proprioception), defined once for datasets and policies.
    oracle       the privileged target-relative state of the oracle-perception variant.
    rollout      one task episode: the policy LeafSystem, TaskPolicy, scoring monitor, recording,
                 and the one definition of an episode's success.
    gym_env      the same closed loop as a gymnasium.Env (HafDrake-v0).

Imports haf_drake.sim and below.
"""
