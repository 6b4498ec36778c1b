# The paper's third open question, rebuilt (issue 31): is the method robust to what
# matters? The experiment's robots, friction, believed model and sensors on the circle;
# the companion studies robustness_corridor, robustness_figure_eight and robustness_goal
# run the same draws on the other tasks (docs/robustness.md).
name: robustness
description: >
  The experiment preset on the circle, with and without each robot's own localisation
  (20 Hz fixes, 5 mm / 0.01 rad): the true wheel radii and half tracks +-1.5 % each
  (uniform, relative to the believed model, so the two robots' calibration errors come
  with the same and opposite signs), the believed payload mass 1.6-2.4 kg against the
  true 2 kg, the true joint offset h 0.085-0.12 m (believed 0.1 m), the true I_b +-20 %,
  the wheels' Coulomb friction at two levels, the force noise x0.5-2, and a sensor-noise seed per
  variant. The small default: 8 draws x 2 localisations x 60 s; the full size in
  docs/robustness.md.
base: experiment
set:
  duration: 60.0
  metrics: {window: [10.0, 60.0]}
grid:
  # κ = 0.02, the filter's first default (the measured table in docs/robustness.md)
  sensors.localisation: [null, {rate: 20.0, odometry_std: 0.02}]
random:
  robots.each.0.r_w: {type: uniform, low: 0.985, high: 1.015, relative: true}
  robots.each.0.b: {type: uniform, low: 0.985, high: 1.015, relative: true}
  robots.each.1.r_w: {type: uniform, low: 0.985, high: 1.015, relative: true}
  robots.each.1.b: {type: uniform, low: 0.985, high: 1.015, relative: true}
  robots.each.0.I_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.1.I_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.overrides.h: {type: uniform, low: 0.085, high: 0.12}
  controller.model.payload.mass: {type: uniform, low: 1.6, high: 2.4}
  # the plant's friction is compiled in: two levels (the experiment's and +50 %)
  plant.coulomb: {type: choice, values: [0.05, 0.075]}
  sensors.force.noise_std: {type: uniform, low: 0.5, high: 2.0, relative: true}
samples: 8
seed: 31
chunk_size: 4
