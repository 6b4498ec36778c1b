"""What a user waits for besides the loop (issue 15): start-up of the quick commands and
the cost of ``pvfc.simulate`` around the loop's own time.

Run: ``python benchmarks/overhead.py [--repeats N]``. Prints, for this checkout:

* the wall time of ``pvfc --help``, ``presets``, ``schema`` and ``validate paper`` in
  a new process (min of N) and whether each imported JAX;
* ``pvfc.simulate("paper")`` after compilation: the whole call ÷ the loop's own
  ``wall_time_s``, min of N calls in one process (the acceptance target is ≤ 1.25).

Timings on a shared machine are noisy: compare ratios measured in one run, never
absolute times from different runs.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
import warnings


def command_start(args: list[str], repeats: int) -> tuple[float, bool]:
    """``(min wall time (s), imported JAX)`` of ``pvfc ARGS`` in a new process.

    Parameters
    ----------
    args : list of str
        The command's arguments.
    repeats : int
        New processes timed.

    Returns
    -------
    tuple of (float, bool)
        The fastest wall time and whether ``jax`` was imported.
    """
    best, jax_seen = float("inf"), False
    for _ in range(repeats):
        t0 = time.perf_counter()
        p = subprocess.run(
            [sys.executable, "-X", "importtime", "-m", "pvfc.cli", *args],
            capture_output=True, text=True, check=True,
        )  # fmt: skip
        best = min(best, time.perf_counter() - t0)
        names = [ln.rsplit("|", 1)[-1].strip() for ln in p.stderr.splitlines() if "|" in ln]
        jax_seen |= any(n.split(".")[0] in ("jax", "jaxlib") for n in names)
    return best, jax_seen


def simulate_ratio(repeats: int) -> tuple[float, float, float]:
    """``(whole call (s), loop (s), min ratio)`` of ``pvfc.simulate("paper")`` calls
    after a first (compiling) one.

    Parameters
    ----------
    repeats : int
        Calls timed.

    Returns
    -------
    tuple of float
        The call and loop times of the call with the smallest ratio, and that ratio.
    """
    import pvfc

    warnings.simplefilter("ignore")
    s = pvfc.load_scenario("paper")
    pvfc.simulate(s)
    best = (float("inf"), 1.0, float("inf"))
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = pvfc.simulate(s)
        whole = time.perf_counter() - t0
        ratio = whole / r.wall_time_s
        if ratio < best[2]:
            best = (whole, r.wall_time_s, ratio)
    return best


def main() -> None:
    """Print the start-up table and the simulate ratio."""
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    print("| command | wall, new process (min) | imports JAX |\n|---|---|---|")
    for args in (["--help"], ["presets"], ["schema"], ["validate", "paper"]):
        t, j = command_start(args, a.repeats)
        print(f"| pvfc {' '.join(args)} | {t:.2f} s | {'yes' if j else 'no'} |")
    whole, loop, ratio = simulate_ratio(a.repeats)
    print(f"\npvfc.simulate('paper') after compilation: {whole:.3f} s, loop {loop:.3f} s, "
          f"whole ÷ loop = {ratio:.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
