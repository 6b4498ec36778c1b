import runpy
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_two_link_arm_example(tmp_path):
    mod = runpy.run_path(str(ROOT / "examples" / "two_link_arm.py"))
    out = tmp_path / "arm.png"
    stats = mod["main"](str(out))
    assert out.stat().st_size > 10_000
    assert stats["energy_drift"] < 1e-8
    assert stats["final_radius_error"] < 0.01
