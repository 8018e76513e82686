"""Campaign outputs from flights.csv: summary.json (with Wilson intervals), plots, replay commands.

Statistics per controller, over the flights that reached an outcome (``completed``: a row that is
not ``error: ...``): success rate k/n with its 95 % Wilson score interval, position-RMSE
percentiles over the flights that have one, crash and failsafe counts. The top level repeats the
figures of the first controller listed (the campaign's primary one) and adds the run's wall time,
flown time, real-time factor per core and worker count.
"""
from __future__ import annotations

import math
import resource
import shlex
from pathlib import Path

import numpy as np

from offboard.campaign.metrics import wilson_interval


def _f(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return math.nan


def _b(v) -> bool:
    return str(v).lower() in ("true", "1")


class Table:
    """The columns of flights.csv the figures need, as compact arrays (about 100 bytes per row,
    whatever the row's text): read once, streaming."""

    def __init__(self, path: Path, c):
        self.path = Path(path)
        self.names = [s.name for s in c.controllers]
        self.params = [n for n, _ in c.parameters]
        self.cols = None

    @classmethod
    def load(cls, path: Path, c) -> "Table":
        from offboard.campaign.flight import columns
        from offboard.campaign.runner import iter_rows
        t = cls(path, c)
        t.cols = columns(c)
        order = {n: k for k, n in enumerate(t.names)}
        flight, ctrl, err, ok, crash, fs, rmse, flown, cpu = ([] for _ in range(9))
        par = {n: [] for n in t.params}
        for r in iter_rows(t.path, columns(c)):
            flight.append(int(r["flight"]))
            ctrl.append(order.get(r["controller"], -1))
            err.append(r["result"].startswith("error"))
            ok.append(_b(r["success"]))
            crash.append(_b(r["crashed"]))
            fs.append(_b(r["failsafe"]))
            rmse.append(_f(r["rmse_pos_m"]))
            flown.append(_f(r["flown_s"]))
            cpu.append(_f(r["flight_wall_s"]) + _f(r["setup_wall_s"]))
            for n in t.params:
                par[n].append(_f(r[n]))
        t.flight = np.array(flight, dtype=np.int64)
        t.ctrl = np.array(ctrl, dtype=np.int16)
        t.error = np.array(err, dtype=bool)
        t.success = np.array(ok, dtype=bool)
        t.crashed = np.array(crash, dtype=bool)
        t.failsafe = np.array(fs, dtype=bool)
        t.rmse = np.array(rmse, dtype=float)
        t.flown = np.array(flown, dtype=float)
        t.fly_wall = np.array(cpu, dtype=float)
        t.par = {n: np.array(v, dtype=float) for n, v in par.items()}
        return t

    def __len__(self) -> int:
        return len(self.flight)

    def row(self, k: int) -> dict:
        """Row k in full (text), read from the file."""
        import itertools

        from offboard.campaign.runner import iter_rows
        return next(itertools.islice(iter_rows(self.path, self.cols), k, None))


def controller_figures(t: Table, j: int, flights: int) -> dict:
    m = t.ctrl == j
    done = m & ~t.error
    n = int(done.sum())
    k = int((t.success & done).sum())
    rm = t.rmse[done]
    rm = rm[np.isfinite(rm)]
    lo, hi = wilson_interval(k, n)

    def q(p):
        return round(float(np.percentile(rm, p)), 6) if rm.size else None
    return {"flights": flights, "completed": n, "successes": k,
            "success_rate": round(k / n, 6) if n else None,
            "success_ci95": [round(lo, 6), round(hi, 6)] if n else None,
            "rmse_p50_m": q(50), "rmse_p95_m": q(95), "rmse_max_m": round(float(rm.max()), 6) if rm.size else None,
            "crashes": int((t.crashed & done).sum()), "failsafes": int((t.failsafe & done).sum()),
            "errors": int((m & t.error).sum())}


def summarize(c, t: Table, wall_s: float, workers: int, out_dir: str, stopped=None, flown_now: int = 0,
              flown_run_s: float = 0.0, cpu: dict | None = None) -> dict:
    per = {s.name: controller_figures(t, j, c.flights) for j, s in enumerate(c.controllers)}
    primary = per[c.controllers[0].name]
    flown_s = float(np.nansum(t.flown)) if len(t) else 0.0
    fly_wall = float(np.nansum(t.fly_wall)) if len(t) else 0.0
    out = dict(primary)
    out.update({
        "campaign": c.name, "mode": c.mode, "seed": c.seed, "digest": c.digest,
        "primary_controller": c.controllers[0].name,
        "wall_s": round(wall_s, 3), "flown_s": round(flown_s, 3),
        "flights_per_s": round(flown_now / wall_s, 3) if wall_s > 0 else None,
        # real time per core: the seconds flown by this run (a resumed run: only its own rows) over
        # (wall x workers)
        "realtime_factor_per_core": round(flown_run_s / (wall_s * workers), 1) if wall_s > 0 and workers else None,
        "realtime_factor_per_core_flights_only": round(flown_s / fly_wall, 1) if fly_wall > 0 else None,
        "workers": workers, "flown_this_run": flown_now, "flown_this_run_s": round(flown_run_s, 3),
        "stopped": stopped,
        "timing": cpu or {},
        # load-independent: seconds flown per CPU second the workers spent (a machine shared with
        # other work slows wall time, not this)
        "realtime_factor_per_cpu_s": (round(flown_run_s / cpu["workers_cpu_s"], 1)
                                      if cpu and cpu.get("workers_cpu_s", 0) > 0
                                      and cpu.get("workers_measured") == workers else None),
        "driver_max_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0, 1),
        "out_dir": out_dir,
        "controllers": per,
    })
    return out


def replay_mode(c, j: int) -> str:
    """"wire" when controller j's flights can be re-flown in wire mode, else the reason they cannot."""
    if c.controllers[j].type == "px4_position":
        return "the baseline (px4_position) flies in direct mode only: the daemon sends no position setpoints"
    return "wire"


def write_replay(c, table: Path, out: Path) -> Path:
    """replay.txt: per flight and controller, the command that re-flies it with a full run folder:
    in wire mode (tlog, samples, plots) where it can, else in direct mode (samples, plots; the reason
    is in the file's header)."""
    from offboard.campaign.flight import columns
    from offboard.campaign.runner import iter_rows
    path = out / "replay.txt"
    camp = shlex.quote(c.path)
    names = [s.name for s in c.controllers]
    modes = {name: (" --mode wire" if replay_mode(c, j) == "wire" else " --mode direct") for j, name in enumerate(names)}
    with open(path, "w") as f:
        f.write("# flight controller result rmse_pos_m: command (re-flies it with a run folder)\n")
        for j, name in enumerate(names):
            why = replay_mode(c, j)
            f.write(f"# {name}: " + ("wire mode (tlog, samples, plots)\n" if why == "wire"
                                     else f"direct mode (samples, plots): {why}\n"))
        for r in iter_rows(table, columns(c)):
            name = r["controller"]
            i = int(r["flight"])
            dest = shlex.quote(str(out / "replay" / f"flight-{i:06d}-{name}"))
            f.write(f"{i} {name} {r.get('result', '')!r} {r.get('rmse_pos_m', '')}: "
                    f"offboard campaign {camp} --fly {i} --controller {shlex.quote(name)}{modes.get(name, '')} "
                    f"--out {dest}\n")
    return path

def write_direct_run(c, j: int, row: dict, trace: dict, events, out: Path, plots: bool = True) -> dict:
    """A direct-mode re-flight's run folder: samples.csv / .npz (the daemon's columns for the
    mission ticks, plus truth), summary.json, and the daemon's plots."""
    import json

    from offboard.runlog import COLUMNS, make_plots
    n = len(trace["t_m"])
    d = {"t_s": np.asarray(trace["t_m"], dtype=float), "t_mission_s": np.asarray(trace["t_m"], dtype=float),
         "phase": np.array(["mission"] * n), "action": np.array([""] * n), "replanned": np.ones(n),
         "solve_ms": np.full(n, np.nan), "status": np.array([""] * n), "latency_ms": np.full(n, np.nan),
         "compute_ms": np.full(n, np.nan), "plan_violation": np.full(n, np.nan),
         "t_vehicle_us": np.full(n, np.nan)}
    x, xr, u = trace["x"], trace["xr"], trace["u"]
    for k in range(12):
        d[f"x{k}"] = x[:, k]
        d[f"xr{k}"] = xr[:, k] if k < 3 else np.full(n, np.nan)
    for k in range(4):
        d[f"u{k}"] = u[:, k]
        d[f"u_plan{k}"] = np.full(n, np.nan)
    if trace.get("x_true") is not None:
        for k in range(12):
            d[f"x_true{k}"] = trace["x_true"][:, k]
    for k in COLUMNS:  # what a direct flight does not trace (the estimator's log, ...) is NaN, never absent
        if k not in d:
            d[k] = np.full(n, np.nan)
    np.savez_compressed(out / "samples.npz", **d)
    cols = list(COLUMNS) + [k for k in d if k.startswith("x_true")]
    with open(out / "samples.csv", "w") as f:
        f.write(",".join(cols) + "\n")
        for r in range(n):
            f.write(",".join(str(d[k][r]) for k in cols) + "\n")
    files = {"csv": str(out / "samples.csv"), "npz": str(out / "samples.npz")}
    if plots and n > 1:
        files.update(make_plots(out, d, c.vehicle))
    summary = dict(row, mode="direct", run_dir=str(out), files=files,
                   events=[{"t_s": round(t, 4), "text": m} if isinstance(t, float) else {"text": str(t)}
                           for t, *m in (events or [])])
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str))
    return {"run_dir": str(out), "files": files}


def plots(c, t: Table, out: Path) -> dict:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = {}
    names = [s.name for s in c.controllers]
    # ---- RMSE CDF
    fig, ax = plt.subplots(figsize=(7, 4))
    for j, name in enumerate(names):
        rm = np.sort(t.rmse[t.ctrl == j])
        rm = rm[np.isfinite(rm)]
        if rm.size:
            ax.step(rm, np.arange(1, rm.size + 1) / rm.size, where="post", label=f"{name} (n = {rm.size})")
    ax.axvline(c.success.rmse_max_m, color="k", ls=":", lw=1, label=f"success threshold {c.success.rmse_max_m:g} m")
    ax.set_xscale("log")
    ax.set_xlabel(f"position RMSE (t >= {c.success.rmse_from_s:g} s) [m]")
    ax.set_ylabel("fraction of flights")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(f"{c.name}: RMSE distribution")
    fig.tight_layout()
    files["rmse_cdf"] = str(out / "rmse_cdf.png")
    fig.savefig(files["rmse_cdf"], dpi=110)
    plt.close(fig)
    # ---- RMSE against each sampled parameter
    varied = [n for n, d in c.parameters if d.kind != "const" and not
              (d.kind == "choice" and any(isinstance(v, str) for v in d.values))]
    if varied:
        ncol = min(3, len(varied))
        nrow = int(math.ceil(len(varied) / ncol))
        fig, axs = plt.subplots(nrow, ncol, figsize=(4.2 * ncol, 3.2 * nrow), squeeze=False)
        markers = "o^sDv"
        for k, pname in enumerate(varied):
            ax = axs[k // ncol][k % ncol]
            for j, name in enumerate(names):
                m = t.ctrl == j
                xv, yv = t.par[pname][m], t.rmse[m]
                ok, crash = t.success[m], t.crashed[m]
                mk = markers[j % len(markers)]
                for sel, col, lab in ((ok, "tab:green", "success"), (~ok & ~crash, "tab:orange", "failure"),
                                      (crash, "tab:red", "crash")):
                    if np.any(sel):
                        ax.scatter(xv[sel], yv[sel], s=8, c=col, marker=mk, alpha=0.6,
                                   label=f"{name} {lab}" if k == 0 else None)
            ax.set_yscale("log")
            ax.set_xlabel(pname)
            ax.set_ylabel("RMSE [m]")
            ax.axhline(c.success.rmse_max_m, color="k", ls=":", lw=1)
            ax.grid(True, alpha=0.3)
        for k in range(len(varied), nrow * ncol):
            axs[k // ncol][k % ncol].axis("off")
        fig.legend(loc="upper right", fontsize=7)
        fig.suptitle(f"{c.name}: RMSE against each sampled parameter")
        fig.tight_layout()
        files["rmse_vs_parameters"] = str(out / "rmse_vs_parameters.png")
        fig.savefig(files["rmse_vs_parameters"], dpi=100)
        plt.close(fig)
    # ---- the worst flight of the primary controller, re-flown (direct mode, deterministic)
    cand = np.flatnonzero((t.ctrl == 0) & np.isfinite(t.rmse))
    if cand.size:
        kw = int(cand[np.argmax(t.rmse[cand])])
        worst = t.row(kw)
        from offboard.campaign.flight import fly_flight
        i = int(worst["flight"])
        row = fly_flight(c, i, 0, record=True, mode="direct")
        tr = row["_trace"]
        tm, x, xr = tr["t_m"], tr["x"], tr["xr"]
        fig = plt.figure(figsize=(11, 4.5))
        ax = fig.add_subplot(1, 2, 1, projection="3d")
        ax.plot(xr[:, 0], xr[:, 1], xr[:, 2], "k--", lw=1, label="reference")
        ax.plot(x[:, 0], x[:, 1], x[:, 2], lw=1.3, label="flown (telemetry)")
        ax.set_xlabel("x north [m]")
        ax.set_ylabel("y west [m]")
        ax.set_zlabel("z up [m]")
        ax.legend(fontsize=8)
        ax2 = fig.add_subplot(1, 2, 2)
        e = np.linalg.norm(x[:, :3] - xr[:, :3], axis=1)
        ax2.plot(tm, e, label="telemetry")
        if tr.get("x_true") is not None:
            ax2.plot(tm, np.linalg.norm(tr["x_true"][:, :3] - xr[:, :3], axis=1), lw=0.8, label="truth")
        ax2.axvline(c.success.rmse_from_s, color="k", ls=":", lw=1)
        ax2.set_xlabel("mission time [s]")
        ax2.set_ylabel("|p - p_ref| [m]")
        ax2.grid(True, alpha=0.3)
        ax2.legend(fontsize=8)
        crash = f", crashed: {worst['crash_reason']}" if _b(worst.get("crashed")) else ""
        fig.suptitle(f"worst flight: {i} ({names[0]}, {worst.get('mission', '')}), RMSE {_f(worst['rmse_pos_m']):.3f} m, "
                     f"{worst['result']}{crash}" + (" (re-flown in direct mode)" if c.mode != "direct" else ""),
                     fontsize=9)
        fig.tight_layout()
        files["worst_flight"] = str(out / "worst_flight.png")
        fig.savefig(files["worst_flight"], dpi=100)
        plt.close(fig)
    return files


__all__ = ["Table", "summarize", "controller_figures", "write_replay", "write_direct_run", "replay_mode", "plots"]
