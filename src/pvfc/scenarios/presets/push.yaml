# A push: a 0.5 s half-sine force pulse of 5 N outward on the object at t = 10 s.
name: push
description: >
  The paper's robots and rod on the unit circle; at t = 10 s the object is pushed
  outward by a 0.5 s half-sine pulse of 5 N peak. The controllers recover the contour;
  recovery_time reports how long it took. Run with --set controller.type=... to compare.
payload: {type: rod, half_length: 0.4, mass: 2.0}
field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, epsilon: 0.05}
# the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
controller: {type: decentralized, mu: 1.0, rho: [0.5, 0.5], energy_ref: 0.5, gamma_ref: 10.0, Kp: 2.0, Kd: 1.0,
             model: {payload: {mass: null, inertia: null, attachments: null}}}
initial:
  object: {x: 1.0, y: 0.0, phi: desired}
  heading: against_travel
disturbances:
  - {type: push, start: 10.0, duration: 0.5, force: [-4.0, 3.0], shape: half_sine}
metrics: {last: 10.0}
duration: 30.0
