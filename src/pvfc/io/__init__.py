"""Result files read back, output folders and streamed logs (the writer of a result
file is :mod:`pvfc.sim.result_file`, one layer down)."""
