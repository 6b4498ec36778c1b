# benchmarks: issue 35's study-throughput figure: the keys of the robustness preset as it stood
# at 2986df8 (1000 paper-length variants of the experiment preset, 9 structure groups).
# Run twice (the first compiles): time pvfc sweep benchmarks/sweep1000.yaml --out DIR --force
name: sweep1000
description: >
  1000 runs of the experiment preset (60 s): the true robots' m_b, I_b, I_w and the
  payload's mass each +-20 % (uniform, relative to the preset), wheel friction and the
  force sensors' noise at three levels each, and the object's initial position offset.
base: experiment
grid: {}
random:
  robots.each.0.m_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.0.I_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.0.I_w: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.1.m_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.1.I_b: {type: uniform, low: 0.8, high: 1.2, relative: true}
  robots.each.1.I_w: {type: uniform, low: 0.8, high: 1.2, relative: true}
  payload.mass: {type: uniform, low: 0.8, high: 1.2, relative: true}
  # the plant's friction and the sensors are compiled in: a few levels, so that the
  # variants fall into 9 groups, each compiled once
  plant.coulomb: {type: choice, values: [0.0002, 0.0004, 0.0008]}
  sensors.force.noise_std: {type: choice, values: [0.1, 0.2, 0.4]}
  initial.object.x: {type: uniform, low: 1.2, high: 1.4}
  initial.object.y: {type: uniform, low: -0.1, high: 0.1}
samples: 1000
seed: 17
chunk_size: 16
