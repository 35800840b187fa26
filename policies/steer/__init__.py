"""HAF-Steer (paper section 4): RL in a spectral latent space of a frozen flow VLA's noise.

Modules:
    spectral   orthonormal DCT-II along time, truncation to K coefficients, zero or noise
               fill on the inverse, coefficient statistics (eq. 5), the DSRL (DC-only) codec.
    inversion  flow reversal: backward Euler integration of the frozen velocity field from a
               chunk to its noise (single-stage, or HAF stage 3 with teacher-forced caches).
    sac        replay buffers with the sparse terminal reward, squashed-Gaussian actor, twin
               LayerNorm critics, BC initialisation (eq. 7), mixed offline-online SAC (eq. 8).
    steering   frozen-VLA wrapper: features, codec decode (eq. 9), steered sampling, the
               offline buffer from demonstrations, run metadata checks.
    diagnostics  flow-reversal round trip of demonstrated chunks (with the codec's fills) and
               the BC-initialised actor's error on held-out demonstrations.
"""
