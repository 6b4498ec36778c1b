# The payload weighs twice what the controllers believe.
name: mass_mismatch
description: >
  The paper's robots and rod, but the rod weighs 4 kg while every controller assumes
  2 kg (controller.model.payload). PVFC still converges, to a circle about 1 cm
  outside the contour (the centripetal force is planned for 2 kg) and about 1 % slower;
  the energy bookkeeping shows the mismatch.
payload: {type: rod, half_length: 0.4, mass: 4.0}
field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, epsilon: 0.05}
controller:
  type: decentralized
  mu: 1.0
  rho: [0.5, 0.5]
  energy_ref: 0.5
  gamma_ref: 10.0
  Kp: 2.0
  Kd: 1.0
  # the believed payload: 2 kg against the true 4 kg; inertia and attachments true
  model: {payload: {mass: 2.0, inertia: null, attachments: null}}
initial:
  object: {x: 1.3, y: 0.0, phi: desired}
  heading: against_travel
metrics: {last: 20.0}
duration: 60.0
