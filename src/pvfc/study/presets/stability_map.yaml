# MODEL.md §7's stability limit, simulated: the robots' body inertia I_b against the
# apparent mass μ of the decentralized law, on the paper's experiment. The report and
# the heat map compare each cell with the margins' prediction.
name: stability_map
description: >
  I_b (both robots, true and believed) x mu x the force filter's bandwidth w_f on the
  paper preset, 30 s each; the filter w_f/(s+w_f) sampled at 2 ms (the paper: w_f = 10
  rad/s). The margins of MODEL.md §7 predict the force loop unstable below a mu that
  grows with I_b and with the filter's lag; the heat maps (one per bandwidth) overlay
  that boundary on the simulated ok/diverged cells.
base: paper
set:
  # 30 s: the orientation loop's slowest predicted growth (Re s = +0.11 1/s) shows
  duration: 30.0
  metrics.last: 10.0
grid:
  robots.overrides.I_b: [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4]
  controller.mu: [0.05, 0.1, 0.2, 0.4, 0.8, 1.6, 3.2, 6.4]
  # structure (the filter is compiled in): three groups, each compiled once per worker
  sensors.force.bandwidth: [5.0, 10.0, 40.0]
chunk_size: 8
