"""The `offboard` CLI as a user runs it (real subprocesses), and README/CI agreement."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def run_cli(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "offboard.cli", *args], capture_output=True, text=True,
                          timeout=timeout, env=env, cwd=ROOT)


def test_bench_json_has_the_figures():
    p = run_cli("bench", "--json", "--duration", "3", "--repeats", "2")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    for k in ("horizon", "iterations", "steps", "median_ms", "p99_ms"):
        assert k in d
    assert d["horizon"] == 40 and d["iterations"] == 2 and d["steps"] == 60
    assert 0 < d["median_ms"] <= d["p99_ms"] <= d["max_ms"]


def test_closed_loop_json(tmp_path):
    p = run_cli("closed-loop", "--json", "--duration", "8")
    assert p.returncode == 0, p.stderr
    d = json.loads(p.stdout)
    runs = {r["reference"]: r for r in d["runs"]}
    assert runs["flatness"]["rmse_pos_m"] < 1e-3 and runs["flatness"]["applied_within_bounds"]


def test_demo_flies_the_papers_direct_inputs_against_px4_1_13(tmp_path):
    """`offboard demo` as the README runs it: the built-in vehicle announces PX4 1.13.3 (v1.14+ ignores
    SET_ACTUATOR_CONTROL_TARGET), the paper's direct inputs fly the helix at the paper's precision."""
    p = run_cli("demo", "--json", "--log-dir", str(tmp_path / "runs"))
    assert p.returncode == 0, p.stderr[-2000:]
    s = json.loads(p.stdout.strip().splitlines()[-1])
    assert s["result"] == "completed", s["result"]
    assert s["interface"] == "actuator"
    assert s["preflight"]["px4_version"] == "1.13.3" and s["preflight"]["refused"] is None, s["preflight"]
    assert s["tx_by_type"].get("SET_ACTUATOR_CONTROL_TARGET", 0) >= 190  # 20 s at 10 Hz
    assert s["rmse_pos_m"] < 1e-5, s["rmse_pos_m"]  # 0.006 mm measured


def test_closed_loop_reports_config_error(tmp_path):
    bad = tmp_path / "v.yaml"
    bad.write_text((ROOT / "config" / "vehicle.yaml").read_text().replace("mass_kg:", "mass_kgs:"))
    p = run_cli("closed-loop", "--vehicle", str(bad))
    assert p.returncode == 2
    assert str(bad) in p.stderr and "mass_kgs" in p.stderr


def test_same_code_runs_without_jit():
    """NUMBA_DISABLE_JIT=1 runs the very same kernels as Python, with the same numbers."""
    code = ("import json,numpy as np;from offboard.control.closed_loop import fly_paper_helix;"
            "r=fly_paper_helix(duration_s=0.3);print(json.dumps(r.x.tolist()))")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    slow = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
    assert slow.returncode == 0, slow.stderr
    fast = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    import numpy as np
    np.testing.assert_allclose(np.array(json.loads(slow.stdout)), np.array(json.loads(fast.stdout)),
                               rtol=1e-9, atol=1e-12)


def test_readme_test_command_is_what_ci_runs():
    readme = (ROOT / "README.md").read_text()
    ci = (ROOT / ".ci" / "run").read_text()
    m = re.search(r'pip install -e "\.\[test\]" && python -m pytest[^\n`]*', ci)
    assert m, "no test command in .ci/run"
    assert m.group(0) in readme
