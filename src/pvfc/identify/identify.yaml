# The identification protocol (docs/identification.md): the `experiment` preset's true
# robots, each run alone (on the floor and on blocks) with seeded multisine wheel torques,
# logged by 4096-count encoders every 2 ms; then the odometry's straight run and UMBmark
# squares, driven with the believed nomad_scout odometry and measured with a tape.
name: identify
robots_from: experiment        # the scenario whose robots and plant friction are the truth
believed: nomad_scout          # the odometry and the parameters not identified (d, L, h)
excitation:                    # on the floor: RMS torque per wheel (N m), band (Hz), period (s)
  {amplitude: 0.4, band: [0.2, 2.0], period: 20.0, seed: 0}
lifted:                        # on blocks (wheels free)
  {amplitude: 0.2, band: [0.2, 2.0], period: 20.0, seed: 1}
duration: 20.0                 # s, each excitation run
period: 0.002                  # s, control and logging
substeps: 2
counts_per_rev: 4096           # the experiment's wheel encoders
side: 4.0                      # m, UMBmark's square
runs: 10                       # UMBmark runs per direction (and straight runs)
straight: 10.0                 # m, the straight run by odometry
tape_std: 0.001                # m, the tape measure
seed: 0
attached:                      # the robots attached to the payload (the floor multisine,
  bandwidth: 10.0              # seeds offset per robot); the force sensor: filter (rad/s),
  noise_std: 0.2               # noise (N), as the experiment's
