"""A wheel (`pip install .`, not editable) carries the default configs: `offboard demo` runs from any
directory. The wheel is built from a copy of the sources (nothing written into the checkout),
installed without its dependencies into a fresh venv that sees this environment's site-packages
through a .pth line (so nothing is downloaded; this environment's editable finder is not run, so the
wheel's own copy is what runs, which the test checks)."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import sysconfig
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
NOT_PACKAGED = {".git", ".venv", "venv", ".ci", "runs", "build", "dist", "out", "results", "compare-out", "tests",
                "tools", "docs", "__pycache__", ".pytest_cache", ".hypothesis"}


def _ignore(_dir, names):
    return [n for n in names if n in NOT_PACKAGED or n.endswith((".egg-info", ".pyc"))]


@pytest.fixture(scope="module")
def wheel_venv(tmp_path_factory):
    """(python, bin folder) of a fresh venv with the project installed from its wheel."""
    tmp = tmp_path_factory.mktemp("wheel")
    src = tmp / "src"
    shutil.copytree(ROOT, src, ignore=_ignore)
    wheels = tmp / "wheels"
    p = subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(wheels), str(src)],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    (whl,) = wheels.glob("ilqr_offboard-*.whl")
    venv = tmp / "venv"
    subprocess.run([sys.executable, "-m", "venv", "--without-pip", str(venv)], check=True, timeout=120)
    py = venv / "bin" / "python"
    p = subprocess.run([sys.executable, "-m", "pip", "--python", str(py), "install", "--no-deps", "--no-index", "-q",
                        str(whl)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    site = Path(subprocess.run([str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
                               capture_output=True, text=True, check=True).stdout.strip())
    outer = {sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]}
    (site / "zz_outer_site_packages.pth").write_text("".join(f"{d}\n" for d in sorted(outer)))
    return py, venv / "bin", venv, whl


def _env(venv: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("OFFBOARD_CONFIG_DIR", "PYTHONPATH", "VIRTUAL_ENV")}
    env["NUMBA_CACHE_DIR"] = str(venv / "numba-cache")  # numba caches by source path: keep the copy's with it
    return env


def test_wheel_ships_the_default_configs(wheel_venv, tmp_path):
    py, _, venv, whl = wheel_venv
    import zipfile
    names = zipfile.ZipFile(whl).namelist()
    shipped = {str(p.relative_to(ROOT / "config")) for p in (ROOT / "config").rglob("*.yaml")}
    assert shipped <= {n.split("/", 1)[1] for n in names if n.startswith("offboard_configs/")}, names
    code = ("import json, offboard, sim_bridge; from offboard.config import default_config_dir; "
            "from offboard.mission import load_mission; d = default_config_dir(); "
            "m = load_mission(d / 'missions' / 'helix.yaml'); "
            "from offboard.campaign.spec import load_campaign; c = load_campaign(d / 'campaigns' / 'robustness.yaml'); "
            "assert len(c.missions) == 5 and c.flights == 1000, c; "
            "print(json.dumps([offboard.__file__, sim_bridge.__file__, str(d), m.name]))")
    p = subprocess.run([str(py), "-c", code], capture_output=True, text=True, cwd=tmp_path, env=_env(venv), timeout=120)
    assert p.returncode == 0, p.stderr
    off, sim, cfg, name = json.loads(p.stdout)
    for f in (off, sim, cfg):  # the wheel's copies, not this checkout's
        assert Path(f).resolve().is_relative_to(venv.resolve()), (f, venv)
    assert name == "paper-helix"


@pytest.mark.slow  # suite budget: the default run loads the wheel's configs and code from elsewhere (above)
def test_wheel_install_runs_the_demo_from_any_directory(wheel_venv, tmp_path):
    """About 16 s (the wheel's kernels are compiled afresh: numba caches by source path); the wheel
    build and venv above take about 4 s."""
    _, bin_dir, venv, _ = wheel_venv
    elsewhere = tmp_path / "somewhere-else"
    elsewhere.mkdir()
    p = subprocess.run([str(bin_dir / "offboard"), "demo", "--json"], capture_output=True, text=True,
                       cwd=elsewhere, env=_env(venv), timeout=300)
    assert p.returncode == 0, p.stderr
    s = json.loads(p.stdout)
    assert s["result"] == "completed" and s["rmse_pos_m"] < 1e-4, s
    assert (elsewhere / s["run_dir"]).resolve().is_relative_to(elsewhere.resolve())  # runs/ under the cwd
