# A person stops the payload for 3 s: the object is pinned by a stiff spring-damper.
name: hold
description: >
  The paper's robots and rod on the unit circle; at t = 10 s the object is held where
  it is for 3 s (a hand: spring 2000 N/m, damper 100 N s/m), then released. PVFC yields (its
  virtual energy stays at E plus the environment's work); a timed-trajectory
  controller pulls ever harder while its reference runs away. Run with
  --set controller.type=centralized or tracking to compare.
payload: {type: rod, half_length: 0.4, mass: 2.0}
field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, epsilon: 0.05}
# the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
controller: {type: decentralized, mu: 1.0, rho: [0.5, 0.5], energy_ref: 0.5, gamma_ref: 10.0, Kp: 2.0, Kd: 1.0,
             model: {payload: {mass: null, inertia: null, attachments: null}}}
initial:
  object: {x: 1.0, y: 0.0, phi: desired}
  heading: against_travel
disturbances:
  - {type: hold, start: 10.0, duration: 3.0, stiffness: 2000.0, damping: 100.0}
metrics: {last: 10.0}
duration: 30.0
