"""Two ways to use both cores for one batch (issue 15): XLA host devices with the batch
sharded over them, against one device (one core). The worker-process way is measured
by ``benchmarks/sweep.py`` and ``benchmarks/endtoend.py``.

    PYTHONPATH=src python benchmarks/host_devices.py [--batch 128]

Each configuration runs in a new process (the device count is fixed when JAX starts):
one device with XLA's threads on one core (pvfc's default), and two host devices
(``--xla_force_host_platform_device_count=2``, XLA's threads on every core) with the
stacked parameters and carries sharded along the batch axis, so ``jit`` partitions the
vmapped loop over the two devices. Only the loop is timed (second of two runs).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

CHILD = r"""
import os, sys, time, warnings
import numpy as np
import jax, jax.numpy as jnp
import pvfc
from pvfc.scenarios.build import build
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P
pvfc.configure(threads=os.environ["THR"])
warnings.simplefilter("ignore")
B = int(sys.argv[1])
base = pvfc.load_scenario("paper")
loops = [build(pvfc.load_scenario(base, f"controller.mu={1 + 0.001 * i}")).loop for i in range(B)]
e0 = loops[0]
_, per = e0.chunking()
stack = lambda *xs: jnp.asarray(np.stack(xs))
params = jax.tree.map(stack, *[e.params() for e in loops])
c = jax.tree.map(stack, *[e0.initial_carry(e.params(), e.initial) for e in loops])
if len(jax.devices()) > 1:
    sh = NamedSharding(Mesh(np.array(jax.devices()), ("b",)), P("b"))
    params, c = jax.device_put(params, sh), jax.device_put(c, sh)
fn = jax.jit(jax.vmap(e0.build(per), in_axes=(0, 0, None)))
comp = fn.lower(params, c, jnp.asarray(0)).compile()
for _ in range(2):
    t0 = time.perf_counter(); c0 = time.process_time()
    e0.run_chunks(comp, params, c)
    t, cpu = time.perf_counter() - t0, time.process_time() - c0
print(f"{len(jax.devices())} {t:.3f} {cpu:.3f}")
"""


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=128)
    a = ap.parse_args()
    print(f"{os.cpu_count()} cores, load {os.getloadavg()[0]:.2f}; {a.batch} paper runs of 60 s")
    print("| configuration | loop wall (s) | s per run | CPU ÷ wall |")
    print("|---|---|---|---|")
    for label, flags, thr in (("1 device, threads on one core", "", "one"),
                              ("2 host devices, sharded batch", "--xla_force_host_platform_"
                               "device_count=2", "all")):  # fmt: skip
        env = {**os.environ, "XLA_FLAGS": flags, "THR": thr}
        out = subprocess.run([sys.executable, "-c", CHILD, str(a.batch)], env=env,
                             capture_output=True, text=True, check=True)  # fmt: skip
        _, t, cpu = out.stdout.split()[-3:]
        t, cpu = float(t), float(cpu)
        print(f"| {label} | {t:.2f} | {t / a.batch:.3f} | {cpu / t:.2f} |")


if __name__ == "__main__":
    main()
