"""Learned policies for haf-drake: flow-matching VLA, HAF-VLA, ACT and HAF-Steer.

Torch + numpy (+ scipy for references; pyarrow + PyAV for datasets) only; never imports pydrake, so models train on a
machine without Drake. Import submodules directly (``from policies.haf_vla import HAFVLA``);
this package file stays light on purpose.

Modules:
    layout      ActionLayout: named command groups and HAF stage masks.
    language    text tokenizers / encoders (learned word embeddings or frozen MiniLM).
    backbone    image encoder, prefix transformer, KVCache (the prefix KV cache).
    action_expert  time-conditioned action expert attending to cached K/V.
    flow_vla    single-stage pi0.5-style flow-matching VLA.
    haf_vla     HAF-VLA: three-stage hierarchical action flow with cross-stage caches.
    act         ACT baseline (CVAE transformer with action chunking).
    normalize   normalization statistics shipped with checkpoints.
    factory     build a policy by kind name (flow, haf, haf-alljoint, haf-armfirst, act).
    checkpoint  save / load run folders, refusing mismatched or corrupt ones.
    runtime     LoadedPolicy: raw-units inference wrapper for the closed loop.
    train       plain training loop (AdamW, warmup+cosine, EMA, validation, resume).
    lerobot     the LeRobot v3 dataset format: layout, writer (LeRobotWriter), validation.
    demo_dataset  the torch reader of LeRobot v3 demonstration folders.
    synthetic   tiny synthetic dataset for tests.
    steer       HAF-Steer: DCT spectral space, flow inversion, SAC, DSRL / Noise BC.
"""

POLICY_KINDS = ("flow", "haf", "haf-alljoint", "haf-armfirst", "act")
