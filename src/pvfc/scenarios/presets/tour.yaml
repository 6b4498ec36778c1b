# A mission over time (issue 33): a schedule of fields and energy, each robot applying
# every change from its own clock and signals (docs/missions.md).
name: tour
description: >
  Two nomad_scout robots carry the paper's rod (2l = 0.8 m, m = 2 kg) on a tour. A
  point attractor takes the object to the start (1, 0); there the task blends over 2 s
  into the clockwise circle of radius 1 m at 0.2 m/s; two laps later (62.8 s on each
  robot's clock after reaching the start) it blends into the self-paced figure eight
  (lemniscate of Gerono, a = 2 m, b = 1 m, centred at (-1, 0), entered at its tip
  s0 = pi/2, where it is tangent to the circle); halfway round the eight the energy
  each robot stores is raised from 0.5 to 2 J/kg over 3 s (an explicit supply: the
  speed doubles, beta = sqrt(E/E_bar) = 2); after one lap of the eight the task blends
  into a point attractor at the goal (1, -1.2) with the energy back at 0.5 J/kg. The
  paper's sensing (2 ms control, force filter 10/(s+10), phi observer at -50, dead
  reckoning); the rod's orientation held constant (phi_off = 0).
robots:
  preset: nomad_scout
payload:
  type: rod
  half_length: 0.4
  mass: 2.0
field:
  type: point
  goal: [1.0, 0.0]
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
  object: {x: 2.2, y: 0.8, phi: 0.0}
  velocity: [0.0, 0.0, 0.0]
  heading: against_travel
  castor: trailing
schedule:
  # 0: at the start, the circle
  - when: {near: [1.0, 0.0], within: 0.05}
    ramp: 2.0
    set:
      field: {type: circle, center: [0.0, 0.0], radius: 1.0, speed: 0.2, clockwise: true}
  # 1: two laps later (2 x 2 pi x 1 m / 0.2 m/s), the figure eight from its tip
  - when: {after: 0, delay: 62.83185307179586}
    ramp: 2.0
    set:
      field: {type: figure_eight, center: [-1.0, 0.0], semi_axes: [2.0, 1.0], speed: 0.2,
              gain: 1.0, length: 0.3, s0: 1.5707963267948966}
  # 2: halfway round the eight, four times the energy: twice the speed
  - when: {pseudo_time: 4.71238898038469}
    ramp: 3.0
    set: {energy: 2.0}
  # 3: after one lap of the eight, the goal, the energy back
  - when: {laps: 1.0}
    ramp: 3.0
    set:
      energy: 0.5
      field: {type: point, goal: [1.0, -1.2], speed: 0.2, radius: 0.2}
metrics:
  window: [20.0, 70.0]  # on the circle
duration: 150.0
seed: 0
