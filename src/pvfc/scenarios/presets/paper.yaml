# The paper's experiment (§5): two Nomad Scouts carry a 0.8 m rod around the unit circle.
name: paper
description: >
  Two nomad_scout robots carry a rod (2l = 0.8 m, m = 2 kg) through passive joints;
  the object's centre follows the circle field (R = 1 m about the origin, CCW,
  v0 = 0.2 m/s, eps = 0.05) and the rod is kept radial. Force sensors filtered by
  10/(s+10), phi observer poles at -50, 2 ms digital control, dead reckoning.
  The robots start facing against the direction of travel: with the joint behind the
  axle (h > 0) they are towed backwards, the stable heading (MODEL.md §3).
robots:
  preset: nomad_scout
payload:
  type: rod
  half_length: 0.4
  mass: 2.0
field:
  type: circle
  center: [0.0, 0.0]
  radius: 1.0
  speed: 0.2
  epsilon: 0.05
  clockwise: false
controller:
  type: decentralized
  mu: 1.0
  rho: [0.5, 0.5]
  # Ē_i = c_i Ē_ref, c_i = μ + ρ_i m = 2 kg: 1 J per robot, 25× the field's
  # ½ c_i v0² = 0.04 J, so V_F stays far from 0 and the relative drift is small.
  energy_ref: 0.5
  flywheel_ref: 1.0
  # convergence rate of the angle to the field 2 γ_ref Ē_ref = 10 1/s (MODEL.md P4)
  gamma_ref: 10.0
  # orientation PD on I_o = 0.107 kg m²: ω_n ≈ 4.3 rad/s, ζ ≈ 1.1
  Kp: 2.0
  Kd: 1.0
  phi_off: 0.0
  v_I: 0.0
  # the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
  model:
    payload: {mass: null, inertia: null, attachments: null}
sensors:
  force: {filter: first_order, bandwidth: 10.0}
  observer: {type: minimal_order, poles: [-50.0, -50.0]}
  encoders: {counts_per_rev: 0, velocity: rate}
  dead_reckoning: true
timing:
  mode: sampled
  period: 0.002
  substeps: 2
initial:
  object: {x: 1.3, y: 0.0, phi: desired}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
metrics:
  last: 20.0
duration: 60.0
seed: 0
