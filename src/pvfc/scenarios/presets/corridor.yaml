# A path through a corridor with two posts (issue 19): the rod turns with the path.
name: corridor
description: >
  Two nomad_scout robots carry the paper's rod (2l = 0.8 m, m = 2 kg) along a path
  through a corridor: a natural cubic spline through waypoints that weaves between two
  round posts (r = 0.25 m). The field is the path's contour-following field (v0 = 0.2
  m/s, convergence length 0.3 m) modulated round the posts, each inflated by 0.3 m
  (a robot's footprint) with a 0.3 m influence margin (pvfc.fields.obstacles); the
  path passes 0.55 m from each post's edge, so the modulation barely touches it and
  keeps any stray object centre out. The rod's orientation reference is tangent to
  the field (the path); the robots are towed backwards, the stable heading (MODEL.md
  §3). The metrics report the minimum clearance of the object's centre and of each
  robot's axle midpoint from the real posts.
robots:
  preset: nomad_scout
payload:
  type: rod
  half_length: 0.4
  mass: 2.0
field:
  type: obstacles
  field:
    type: path
    points: [[0.0, 0.0], [2.0, 0.0], [3.5, -0.4], [5.0, 0.0], [6.5, 0.4], [8.0, 0.0], [10.0, 0.0]]
    closed: false
    speed: 0.2
    length: 0.3
  obstacles:
    - {type: circle, center: [3.5, 0.4], radius: 0.25, inflate: 0.3}
    - {type: circle, center: [6.5, -0.4], radius: 0.25, inflate: 0.3}
  margin: 0.3
  tangent_gain: 1.0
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
  orientation: tangent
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
  object: {x: 0.0, y: 0.15, phi: desired}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
metrics:
  window: [10.0, 50.0]
duration: 50.0
seed: 0
