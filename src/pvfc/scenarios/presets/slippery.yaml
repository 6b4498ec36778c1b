# The paper's experiment on a slippery floor (μ = 0.2): only the MuJoCo plant has wheels that slip.
name: slippery
description: >
  The paper scenario on the MuJoCo plant with ground friction μ = 0.2 (a polished or
  dusty floor; rubber on dry concrete is about 0.8). The start asks for 2.9 N m per wheel,
  58 N of traction against about 25 N that the floor gives, so the wheels slip for the
  first second; the encoders then see motion the robots do not make and dead reckoning
  drifts (about 1 mm). The decentralized PVFC still converges (contour error 1.4 mm rms
  over the last 20 s against 0.25 mm at μ = 1). At μ ≤ 0.16 it does not: the wheels spin
  up and the run diverges within 0.5 s, unless the torques are limited to what the floor
  can carry (--set plant.torque_limit=0.5 converges down to μ = 0.1). Study:
  benchmarks/mujoco_slippery.py; README, "MuJoCo plant".
robots:
  preset: nomad_scout
payload: {type: rod, half_length: 0.4, mass: 2.0}
field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, epsilon: 0.05}
controller:
  type: decentralized
  mu: 1.0
  rho: [0.5, 0.5]
  energy_ref: 0.5
  flywheel_ref: 1.0
  gamma_ref: 10.0
  Kp: 2.0
  Kd: 1.0
  # the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
  model:
    payload: {mass: null, inertia: null, attachments: null}
sensors:
  force: {filter: first_order, bandwidth: 10.0}
  observer: {type: minimal_order, poles: [-50.0, -50.0]}
  encoders: {counts_per_rev: 0, velocity: rate}
  dead_reckoning: true
timing: {mode: sampled, period: 0.002}
plant:
  type: mujoco
  mujoco: {friction: 0.2}
initial:
  object: {x: 1.3, y: 0.0, phi: desired}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
metrics: {last: 20.0}
duration: 60.0
seed: 0
