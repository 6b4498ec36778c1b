# A stiff wall across the top of the circle blocks the payload's path.
name: wall
description: >
  The paper's robots and rod on the unit circle; a stiff spring-damper wall at
  y = 0.9 m (normal -y) cuts off the top of the circle. The object slides along it
  and rejoins the contour past it; peak_contact_force compares how hard each
  controller pushes into the wall.
payload: {type: rod, half_length: 0.4, mass: 2.0}
field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, epsilon: 0.05}
# the believed payload (MODEL.md §4-§5): null is the true payload's value, no mismatch
controller: {type: decentralized, mu: 1.0, rho: [0.5, 0.5], energy_ref: 0.5, gamma_ref: 10.0, Kp: 2.0, Kd: 1.0,
             model: {payload: {mass: null, inertia: null, attachments: null}}}
initial:
  object: {x: 1.0, y: 0.0, phi: desired}
  heading: against_travel
disturbances:
  - {type: wall, point: [0.0, 0.9], normal: [0.0, -1.0], stiffness: 5000.0, damping: 100.0}
metrics: {last: 10.0}
duration: 40.0
