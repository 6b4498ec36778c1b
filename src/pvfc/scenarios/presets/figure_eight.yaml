# A self-paced figure eight (issue 19): the path crosses itself, so the field has a
# pseudo-time, and each robot's PVFC runs on the augmented system (x_o, s).
name: figure_eight
description: >
  Two nomad_scout robots carry the paper's rod (2l = 0.8 m, m = 2 kg) round a figure
  eight (lemniscate of Gerono, q_d(s) = (a sin s, b sin 2s), a = 2 m, b = 1 m; it
  crosses itself at the origin). A time-invariant field cannot encode a crossing, so
  the field is V(x, s) = w q_d'(s) + K (q_d(s) - x)/sqrt(1 + |q_d(s) - x|^2/l^2) with
  the pseudo-time s as an extra coordinate of each robot's virtual system
  (self-pacing, paper §2.1 and its refs. (4)(5)): each robot integrates its own copy
  of (s, ds/dt) from its own signals, starting from s = 0 at rest, and PVFC drives
  ds/dt to w = 2 pi v/L (mean speed v = 0.2 m/s, perimeter L = 12.2 m: a lap takes
  61 s). The rod's orientation reference is the path's tangent at q_d(s). The paper's
  sensing: 2 ms digital control, force filter 10/(s+10), phi observer at -50, dead
  reckoning. The object starts 0.3 m off the crossing and is on the path within
  10 s; the metrics window [10, 135] s holds two laps after that.
robots:
  preset: nomad_scout
payload:
  type: rod
  half_length: 0.4
  mass: 2.0
field:
  type: figure_eight
  center: [0.0, 0.0]
  semi_axes: [2.0, 1.0]
  speed: 0.2
  gain: 1.0
  length: 0.3
  s0: 0.0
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
  object: {x: 0.0, y: 0.3, phi: desired}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
metrics:
  window: [10.0, 135.0]
duration: 135.0
seed: 0
