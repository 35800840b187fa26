# Unitree G1's departures from ControllerConfig's defaults (controllers/controller.py, tuned on
# Talos); any ControllerConfig field may be set here, and a scenario's `controller:` goes on top.
walking:
  # G1's size: its feet stand 0.237 m apart at the nominal posture (the hip spacing), its legs
  # are shorter (at most 0.20 m forward per step) and its 34 kg sways faster than Talos's 90 kg.
  limits: {width: 0.237, min_width: 0.20, max_width: 0.36, max_forward: 0.20, max_backward: 0.10}
  timing: {single_support: 0.45, double_support: 0.12, lift_height: 0.04}
  # A stop step ends with the capture point between the feet, 0.12 m from a sole centre: beyond
  # Talos's lateral deadband (0.05 m past a 0.03 m half-width sole), so each stop step was moved
  # inward and the stop never ended.
  adjust_deadband: [0.10, 0.10]
