"""The campaign driver: flights as Dask futures, rows streamed to disk as they finish.

One code path for a local pool and a cluster: a ``dask.distributed.Client`` on a ``LocalCluster``
(``workers`` processes, one thread each) or on an existing scheduler's address. Flights are
submitted with ``retries=2`` through a bounded window (``as_completed(...).add``), so the driver
holds a few dozen futures, never one per flight; a big campaign packs up to 16 flights into one
task (``chunk_size``), a small one flies one flight per task. Each finished row is appended to flights.csv and
flushed; at the end (or on Ctrl-C) the table is rewritten sorted by flight and controller, and
summary.json, the plots and replay.txt are written.

A worker that dies mid-flight: the scheduler re-runs the flight elsewhere (the local cluster allows
2 such failures per flight, ``distributed.scheduler.allowed-failures``; a cluster's scheduler
should be started with the same, docs/campaigns.md). Every attempt is logged as a Dask event
(topic ``ilqr-offboard-campaign``); the driver counts them into the ``attempts`` column. A flight
that still fails is a row with ``result`` = ``error: ...``.

``resume``: rows already in DIR/flights.csv are kept and not flown again (the campaign must be the
same: its digest is checked against DIR/campaign.json).
"""
from __future__ import annotations

import csv
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

from offboard.campaign.flight import columns, fly_flight
from offboard.campaign.spec import Campaign

EVENT_TOPIC = "ilqr-offboard-campaign"


class CampaignStopped(Exception):
    pass


def need_dask():
    try:
        import dask  # noqa: F401
        from dask import distributed  # noqa: F401
    except ImportError as exc:
        raise RuntimeError("campaigns run on Dask: install the `campaign` extra, "
                           "pip install 'ilqr-offboard[campaign]' (dask[distributed], tqdm)") from exc


def _task(c: Campaign, pairs: list, run_id: str = "") -> list:
    """What a worker runs: flights (i, j) one after the other, each announced by an event when its
    attempt starts; returns their rows."""
    try:
        from distributed import get_worker
        worker = get_worker()
    except Exception:  # noqa: BLE001 - outside a worker (tests) there is nothing to log to
        worker = None
    rows = []
    for i, j in pairs:
        if worker is not None:
            worker.log_event(EVENT_TOPIC, {"run": run_id, "flight": i, "controller": j})
        row = fly_flight(c, i, j)
        row.pop("run_dir", None)
        rows.append(row)
    return rows


def chunk_size(n_todo: int, n_workers: int) -> int:
    """Flights per task: one while a campaign is small, up to 16 for a big one (about 16 tasks per
    worker and more): a task costs the scheduler and the driver some milliseconds, a direct-mode
    flight only tens of them."""
    return max(1, min(16, n_todo // (16 * max(n_workers, 1))))


def fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "" if math.isnan(v) else repr(v)
    return str(v).replace("\r", " ").replace("\n", " ")   # one physical line per row


def iter_rows(path: Path, cols: list[str]):
    """Rows of a flights.csv as text dicts, one at a time; a torn last line (a driver killed
    mid-write) is skipped."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        r = csv.reader(f)
        header = next(r, None)
        if header is None:
            return
        if header != cols:
            raise ValueError(f"{path}: columns differ from this campaign's ({len(header)} vs {len(cols)})")
        for rec in r:
            if len(rec) == len(cols):
                yield dict(zip(cols, rec))


def read_rows(path: Path, cols: list[str]) -> list[dict]:
    """All rows (tests and small tables; the driver itself streams)."""
    return list(iter_rows(path, cols))


def sort_table(path: Path, cols: list[str], c: Campaign) -> int:
    """Rewrite the table sorted by (flight, controller), one row per pair (the last one wins), in
    O(rows) small integers of memory: keys and byte offsets, then the lines copied in order."""
    import numpy as np
    order = {s.name: k for k, s in enumerate(c.controllers)}
    tmp = path.with_suffix(".csv.tmp")
    if not path.exists():
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerow(cols)
        os.replace(tmp, path)
        return 0
    flights, ctrls, offs = [], [], []
    with open(path, "rb") as f:
        header = f.readline()
        if header.decode().rstrip("\r\n").split(",") != cols:
            raise ValueError(f"{path}: columns differ from this campaign's")
        while True:
            off = f.tell()
            line = f.readline()
            if not line:
                break
            rec = next(csv.reader([line.decode()]), [])
            if len(rec) != len(cols) or not line.endswith(b"\n"):
                continue  # torn
            flights.append(int(rec[0]))
            ctrls.append(order.get(rec[1], 99))
            offs.append(off)
    fl = np.array(flights, dtype=np.int64)
    ct = np.array(ctrls, dtype=np.int64)
    of = np.array(offs, dtype=np.int64)
    del flights, ctrls, offs
    idx = np.lexsort((np.arange(len(fl)), ct, fl))   # by flight, controller, then file order
    n = 0
    with open(path, "rb") as src, open(tmp, "wb") as dst:
        dst.write(header)
        for a, k in enumerate(idx):
            nxt = idx[a + 1] if a + 1 < len(idx) else None
            if nxt is not None and fl[nxt] == fl[k] and ct[nxt] == ct[k]:
                continue  # a later row for the same pair wins
            src.seek(int(of[k]))
            dst.write(src.readline())
            n += 1
        dst.flush()
        os.fsync(dst.fileno())
    os.replace(tmp, path)
    return n


def _client(workers: int | None, scheduler: str | None):
    import dask
    from dask.distributed import Client, LocalCluster
    if scheduler:
        client = Client(scheduler, timeout="30s")
        return client, None
    n = workers or os.cpu_count() or 1
    # Ctrl-C is the driver's: worker processes start with SIGINT ignored (inherited across exec), so a
    # terminal's Ctrl-C reaches the driver alone, which then stops the pool in order
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        # the workers' statistical profiler samples every task thread each 10 ms: ~20 % of a flight's CPU
        with dask.config.set({"distributed.scheduler.allowed-failures": 2,
                              "distributed.worker.profile.enabled": False}):
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0",   # its HTTP server: loopback, any port
                                   silence_logs=logging.ERROR)
            client = Client(cluster)
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    return client, cluster


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process so far (what client.run asks each worker)."""
    import resource
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def _workers_cpu(client) -> dict:
    try:
        return client.run(_cpu_s)
    except Exception:  # noqa: BLE001 - a worker going away mid-call: no CPU figure, not a failure
        return {}


def _worker_threads(client) -> int:
    try:
        info = client.scheduler_info(n_workers=-1)
    except TypeError:  # older distributed
        info = client.scheduler_info()
    return sum(int(w.get("nthreads", 1)) for w in info.get("workers", {}).values())


def run_campaign(c: Campaign, out_dir: str | os.PathLike, workers: int | None = None, scheduler: str | None = None,
                 resume: bool = False, progress: bool | None = None, stop_after: int | None = None,
                 plots: bool = True, argv_hint: str | None = None) -> dict:
    """Fly every (flight, controller) not yet in out_dir/flights.csv; returns the summary."""
    need_dask()
    from dask.distributed import as_completed
    from offboard.campaign import report

    import uuid
    wall0 = time.monotonic()
    run_id = uuid.uuid4().hex[:12]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cols = columns(c)
    table = out / "flights.csv"
    meta_path = out / "campaign.json"
    if resume:
        if not meta_path.exists():
            raise ValueError(f"--resume {out}: no campaign.json there (not a campaign folder)")
        meta = json.loads(meta_path.read_text())
        if meta.get("digest") != c.digest:
            raise ValueError(f"--resume {out}: that folder holds campaign {meta.get('name')!r} with digest "
                             f"{meta.get('digest')}, this file gives {c.digest}: not the same flights")
    elif table.exists() and next(iter_rows(table, cols), None) is not None:
        raise ValueError(f"{out} already holds flights.csv: use --resume {out} to continue it, or another --out")
    meta = {"name": c.name, "source": c.path, "digest": c.digest, "seed": c.seed, "mode": c.mode,
            "flights": c.flights, "controllers": [s.name for s in c.controllers],
            "parameters": {n: d.describe() for n, d in c.parameters}, "columns": cols}
    meta_path.write_text(json.dumps(meta, indent=2))
    names = [s.name for s in c.controllers]
    sort_table(table, cols, c)   # a consistent file (sorted, no torn line) before anything is appended
    done = {(int(r["flight"]), r["controller"]) for r in iter_rows(table, cols)} if resume else set()
    n_total = c.flights * len(c.controllers)
    n_todo = n_total - len([k for k in done if k[0] < c.flights])

    def todo():
        for i in range(c.flights):
            for j in range(len(c.controllers)):
                if (i, names[j]) not in done:
                    yield (i, j)

    f = open(table, "a", newline="")
    w = csv.writer(f)
    if progress is None:
        progress = sys.stderr.isatty()
    from tqdm import tqdm
    bar = tqdm(total=n_total, initial=n_total - n_todo, unit="flight", disable=not progress,
               file=sys.stderr, dynamic_ncols=True, smoothing=0.05)
    client = cluster = None
    stopped = None
    flown_now = 0
    flown_run_s = 0.0
    startup_s = teardown_s = None
    cpu0 = cpu1 = {}
    drv0 = drv1 = _cpu_s()
    n_workers = 0
    errors = 0
    attempts = _Attempts(run_id)
    subscribed = False
    try:
        client, cluster = _client(workers, scheduler)
        startup_s = time.monotonic() - wall0
        n_workers = _worker_threads(client) or (workers or 0)
        try:
            client.subscribe_topic(EVENT_TOPIC, attempts.on_event)
            subscribed = True
        except Exception:  # noqa: BLE001 - a scheduler without events: attempts stay 1
            pass
        cpu0 = _workers_cpu(client)
        drv0 = _cpu_s()
        c_f = client.scatter(c, broadcast=True)
        k = chunk_size(n_todo, n_workers)
        pending = todo()
        window = max(32, 8 * max(n_workers, 1))
        keys = {}
        n_sub = [0]

        def submit_next(ac=None):
            pairs = [p for _, p in zip(range(k), pending)]
            if not pairs:
                return None
            # one task group for the run (a tuple key): the scheduler keeps per-group records
            fut = client.submit(_task, c_f, pairs, run_id, key=(f"campaign-flights-{run_id}", n_sub[0]),
                                retries=2, pure=False)
            n_sub[0] += 1
            keys[fut.key] = pairs
            if ac is not None:
                ac.add(fut)
            return fut

        first = [fu for fu in (submit_next() for _ in range(window)) if fu is not None]
        ac = as_completed(first)
        for fut in ac:
            pairs = keys.pop(fut.key)
            if fut.status == "finished":
                rows_now = fut.result()
            else:
                exc = fut.exception()
                errors += len(pairs)
                rows_now = [{"flight": i, "controller": names[j],
                             "result": f"error: {type(exc).__name__}: {exc}"[:300]} for i, j in pairs]
            fut.release()
            del fut
            for (i, j), row in zip(pairs, rows_now):
                row["attempts"] = attempts.pop(i, j)
                w.writerow([fmt(row.get(key)) for key in cols])
                flown_now += 1
                v = row.get("flown_s")
                if isinstance(v, (int, float)) and math.isfinite(v):
                    flown_run_s += v
            f.flush()
            bar.update(len(pairs))
            if stop_after is not None and flown_now >= stop_after:
                raise CampaignStopped(f"stopped after {flown_now} flights (stop_after)")
            submit_next(ac)
    except KeyboardInterrupt:
        stopped = "interrupted (Ctrl-C)"
    except CampaignStopped as exc:
        stopped = str(exc)
    finally:
        bar.close()
        f.close()
        if client is not None:
            if subscribed:
                # before the client closes: a worker still flying after Ctrl-C logs its next flight's
                # start, and the scheduler would forward it to the closed client (a CRITICAL traceback)
                try:
                    client.unsubscribe_topic(EVENT_TOPIC)
                except Exception:  # noqa: BLE001 - a scheduler already gone: nothing to forward
                    pass
            cpu1 = _workers_cpu(client)
        drv1 = _cpu_s()
        t_down = time.monotonic()
        for thing in (client, cluster):
            if thing is not None:
                try:
                    thing.close(timeout=10)
                except Exception:  # noqa: BLE001 - closing after Ctrl-C may race the workers' exit
                    pass
        teardown_s = time.monotonic() - t_down
    sort_table(table, cols, c)
    del done
    tab = report.Table.load(table, c)
    wall_s = time.monotonic() - wall0
    both = [a for a in cpu0 if a in cpu1]
    cpu = {"workers_cpu_s": round(sum(cpu1[a] - cpu0[a] for a in both), 3), "workers_measured": len(both),
           "driver_cpu_s": round(drv1 - drv0, 3),
           "startup_wall_s": None if startup_s is None else round(startup_s, 3),
           "teardown_wall_s": None if teardown_s is None else round(teardown_s, 3)}
    summary = report.summarize(c, tab, wall_s=wall_s, workers=n_workers, out_dir=str(out), stopped=stopped,
                               flown_now=flown_now, flown_run_s=flown_run_s, cpu=cpu)
    (out / "summary.json").write_text(json.dumps(summary, indent=2))
    report.write_replay(c, table, out)
    if plots and len(tab):
        try:
            summary["plots"] = report.plots(c, tab, out)
            (out / "summary.json").write_text(json.dumps(summary, indent=2))
        except Exception as exc:  # noqa: BLE001 - a plot failure must not lose the table
            summary["plots_error"] = f"{type(exc).__name__}: {exc}"
    return summary


class _Attempts:
    """Attempts per flight from the workers' start events (Client.subscribe_topic): counted while a
    flight is in flight, taken when its row is written, so this holds only the flights in flight."""

    def __init__(self, run_id: str):
        import threading as _th
        self.run_id = run_id
        self.lock = _th.Lock()
        self.count: dict = {}

    def on_event(self, event) -> None:
        _t, msg = event
        try:
            if msg.get("run") != self.run_id:
                return
            key = (int(msg["flight"]), int(msg["controller"]))
        except (AttributeError, KeyError, TypeError, ValueError):
            return
        with self.lock:
            self.count[key] = self.count.get(key, 0) + 1

    def pop(self, i: int, j: int) -> int:
        """Attempts of a finished flight (1 when its start event has not arrived yet)."""
        with self.lock:
            return max(1, self.count.pop((i, j), 1))


__all__ = ["run_campaign", "read_rows", "iter_rows", "sort_table", "need_dask", "EVENT_TOPIC"]
