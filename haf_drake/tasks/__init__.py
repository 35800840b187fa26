"""The household tasks on top of the simulated robot: scenes, task specs, scoring, rollouts.

Modules:
    scene        the object library of models/objects.yaml (built in the plant by sim.objects).
    specs        the seven tasks: layouts, instructions, randomization, the milestone Scorer.
    observation  ``observation.state`` (proprioception), defined once for datasets and policies.
    oracle       the privileged target-relative state of the oracle-perception variant.
    rollout      one task episode: the station with the task's scene, the policy LeafSystem beside
                 it, TaskPolicy, scoring monitor, recording, and the one definition of success.
    gym_env      the same station as a gymnasium.Env (HafDrake-v0).

Imports haf_drake.sim and below.
"""
