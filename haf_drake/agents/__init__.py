"""What drives a task episode: the scripted expert, the VLA policies, the policy registry.

Modules:
    experts      the scripted teleoperation expert of every task (privileged state in).
    takeover     expert takeover (DAgger-style): a learner drives, the expert finishes.
    vla_policy   a trained VLA checkpoint as a receding-horizon chunked policy, with latency.
    steered      the VLA policy whose noise a HAF-Steer agent picks; checkpoint loaders.
    registry     a policy by name: ``scripted`` or ``KIND:RUN`` (optionally steered).

Imports haf_drake.tasks and below.
"""
