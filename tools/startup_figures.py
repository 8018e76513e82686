"""Start-up cost of one mission, as a flight pays it: `load_mission` and `mpc_from_config` wall
time, RSS after start-up and its peak (VmHWM), and the bytes the MPC's reference holds. The kernels
are warmed on a short helix first (numba cache), so the figures are the mission's own. Prints JSON.

    python tools/startup_figures.py config/missions/soak_1h.yaml [--no-estimation]
"""
from __future__ import annotations

import argparse
import dataclasses
import gc
import json
import time

import numpy as np

from offboard.control.mpc import ControllerConfig, mpc_from_config
from offboard.control.reference import Helix
from offboard.mission import load_mission
from offboard.model.params import VehicleParams


def _status_mb(key: str) -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith(key + ":"):
                return int(line.split()[1]) / 1024.0
    raise KeyError(key)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission")
    ap.add_argument("--no-estimation", action="store_true", help="the x_d, u_d path (estimation.enabled false)")
    a = ap.parse_args()
    params = VehicleParams.load()
    ctrl = ControllerConfig.load()
    if a.no_estimation:
        ctrl = ctrl.with_(estimation=dataclasses.replace(ctrl.estimation, enabled=False))
    mpc_from_config(params, ctrl, Helix(), 1.0).warm_up()
    gc.collect()
    rss_before = _status_mb("VmRSS")
    t0 = time.perf_counter()
    m = load_mission(a.mission, params)
    t1 = time.perf_counter()
    mpc = mpc_from_config(params, ctrl, m.trajectory(), m.duration_s)
    t2 = time.perf_counter()
    gc.collect()
    ref_bytes = sum(v.nbytes for v in vars(mpc.reference).values() if isinstance(v, np.ndarray))
    print(json.dumps({"mission": a.mission, "duration_s": round(m.duration_s, 1),
                      "estimation": ctrl.estimation.enabled, "load_mission_s": round(t1 - t0, 4),
                      "mpc_from_config_s": round(t2 - t1, 4), "rss_mb_before": round(rss_before, 1),
                      "rss_mb_after_startup": round(_status_mb("VmRSS"), 1), "rss_mb_peak": round(_status_mb("VmHWM"), 1),
                      "reference_mb": round(ref_bytes / 1e6, 3)}))


if __name__ == "__main__":
    main()
