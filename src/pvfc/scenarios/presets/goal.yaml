# Point-to-point transport (issue 19): the object ends at rest at the goal.
name: goal
description: >
  Two nomad_scout robots carry the paper's rod (2l = 0.8 m, m = 2 kg) from the origin to
  the goal (2, 1) m on the point attractor V = -v0 (x - g)/sqrt(|x - g|^2 + r^2)
  (v0 = 0.2 m/s, r = 0.2 m: the speed vanishes at the goal, the final approach rate is
  v0/r = 1 1/s). The rod keeps a constant orientation (phi_d = 0). PVFC conserves the
  virtual energy: as the object stops, its kinetic energy goes back into the robots'
  flywheels. Ideal sensing in continuous timing, so that the energy sum is conserved
  to the integrator's accuracy.
robots:
  preset: nomad_scout
payload:
  type: rod
  half_length: 0.4
  mass: 2.0
field:
  type: point
  goal: [2.0, 1.0]
  speed: 0.2
  radius: 0.2
controller:
  type: decentralized
  mu: 1.0
  rho: [0.5, 0.5]
  energy_ref: 0.5
  flywheel_ref: 1.0
  gamma_ref: 10.0
  Kp: 2.0
  Kd: 1.0
  phi_off: 0.0
  orientation: constant
  v_I: 0.0
  # the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
  model:
    payload: {mass: null, inertia: null, attachments: null}
sensors:
  force: {filter: ideal}
  observer: {type: exact}
  encoders: {counts_per_rev: 0, velocity: rate}
  dead_reckoning: false
timing:
  mode: continuous
  period: 0.002
initial:
  object: {x: 0.0, y: 0.0, phi: desired}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
metrics:
  last: 5.0
duration: 40.0
seed: 0
