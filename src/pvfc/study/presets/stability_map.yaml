# MODEL.md §7's stability limit, simulated: the robots' body inertia I_b against the
# apparent mass μ of the decentralized law, on the paper's experiment. The report and
# the heat map compare each cell with the margins' prediction.
name: stability_map
description: >
  I_b (both robots, true and believed) x mu on the paper preset, 10 s each; the force
  filter 10/(s+10) sampled at 2 ms. The margins of MODEL.md §7 predict the force loop
  unstable below a mu that grows with I_b; the heat map overlays that boundary on the
  simulated ok/diverged cells.
base: paper
set:
  duration: 10.0
  metrics.last: 5.0
grid:
  robots.overrides.I_b: [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4]
  controller.mu: [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4]
chunk_size: 8
