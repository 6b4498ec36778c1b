"""Mutation check of the test suite (issue 14): one sign or coefficient changed in each
of five places of the mathematics; each mutant must make at least one test fail.

    python3 tools/mutation_check.py            # from the repository root; ~10 min

Each mutant is applied to a fresh copy of ``src/`` in a temporary folder, and the tests
that guard that place run against it (``PYTHONPATH``), stopping at the first failure;
hypothesis' shrinking is skipped (profile ``mutation`` of tests/conftest.py) so a caught
mutant is reported in seconds. Prints, per mutant, the first failing test.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (name, file, original text, mutated text, tests to run)
MUTANTS = [
    ("robot mass matrix: 2 I_w → 1.9 I_w in M_r[1,1]", "models/robot.py",
     "m22 = p.I_b + p.m_b * p.a**2 + 2.0 * p.I_w * p.b**2 / p.r_w**2",
     "m22 = p.I_b + p.m_b * p.a**2 + 1.9 * p.I_w * p.b**2 / p.r_w**2",
     ["tests/test_models.py"]),
    ("minor loop: (ν − λ)/μ → (ν + λ)/μ", "control/decentralized.py",
     "(nu - force) / mu", "(nu + force) / mu",
     ["tests/test_control.py"]),
    ("observer: Γ1 (φ_k − φ_{k−1}) → Γ1 (φ_k + φ_{k−1})", "sensors/observer.py",
     "G1 * (phi_m - st.phi_prev)[:, None]", "G1 * (phi_m + st.phi_prev)[:, None]",
     ["tests/test_sensors.py"]),
    ("φ_d: atan2(y, x) → atan2(x, y)", "fields/reference.py",
     "raw = jnp.arctan2(r[1], r[0]) + phi_off", "raw = jnp.arctan2(r[0], r[1]) + phi_off",
     ["tests/test_oracles.py", "tests/test_control.py"]),
    ("dead reckoning: mid-heading θ + Δθ/2 → θ + Δθ", "sensors/encoders.py",
     "th_mid = pose[2] + 0.5 * dth", "th_mid = pose[2] + 1.0 * dth",
     ["tests/test_sensors.py", "tests/test_realism.py"]),
]


def run(name, rel, old, new, tests) -> str:
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "src"
        shutil.copytree(ROOT / "src", src)
        f = src / "pvfc" / rel
        text = f.read_text(encoding="utf-8")
        if text.count(old) != 1:
            return f"NOT APPLIED ({old!r} found {text.count(old)} times)"
        f.write_text(text.replace(old, new), encoding="utf-8")
        env = dict(os.environ, PYTHONPATH=str(src))
        p = subprocess.run(
            [sys.executable, "-m", "pytest", "-q", "-x", "-p", "no:cacheprovider",
             "--hypothesis-profile=mutation", *tests],
            cwd=ROOT, env=env, capture_output=True, text=True,
        )  # fmt: skip
        if p.returncode == 0:
            return "SURVIVED (no test failed)"
        m = re.search(r"^FAILED (\S+)", p.stdout, re.M)
        return f"caught by {m.group(1) if m else '(collection error)'}"


def main() -> None:
    for name, rel, old, new, tests in MUTANTS:
        print(f"{name}: {run(name, rel, old, new, tests)}", flush=True)


if __name__ == "__main__":
    main()
