"""`offboard compare` (paper Section IV) on a shortened scenario: JSON, files, numbers."""
from __future__ import annotations

import csv
import io
import json
import math
from contextlib import redirect_stderr, redirect_stdout

import pytest

from offboard import compare
from offboard.control.baselines import TABLE1_RUNTIME_S

DURATION_S = 7.0
REQUIRED = ("solver_time_s", "median_step_ms", "p99_step_ms", "rmse_pos_m", "max_err_pos_m",
            "steady_state_err_m", "max_bound_violation", "paper_runtime_s")
FILES = ("fig2_position.png", "fig3_attitude.png", "fig4_inputs.png", "helix_3d.png",
         "table1.csv", "table1.md", "compare.json")


class _Terminal(io.StringIO):
    """A stderr that claims to be a terminal (the progress bar's condition)."""

    def isatty(self):
        return True


@pytest.fixture(scope="module")
def result(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    so, se = io.StringIO(), _Terminal()
    with redirect_stdout(so), redirect_stderr(se):
        rc = compare.main(["--out", str(out), "--json", "--duration", str(DURATION_S)])
    return rc, so.getvalue(), se.getvalue(), out


def _numbers(d):
    for k, v in d.items():
        if isinstance(v, dict):
            yield from _numbers(v)
        elif isinstance(v, (int, float)) and not isinstance(v, bool):
            yield k, v


def test_prints_one_json_object_and_nothing_on_stderr(result):
    rc, out, err, _ = result
    assert rc == 0
    assert err == ""  # no progress bar with --json, even on a terminal
    assert out.count("\n") == 1
    d = json.loads(out)
    assert set(d["methods"]) == {"ilqr", "nmpc", "ilqr_mpc"}
    for m, row in d["methods"].items():
        for k in REQUIRED:
            assert k in row, (m, k)
        assert row["paper_runtime_s"] == TABLE1_RUNTIME_S[m]
        for k, v in _numbers(row):
            assert math.isfinite(v), (m, k, v)
    assert d["scenario"]["duration_s"] == DURATION_S
    # variants: both tau schedules and the flatness reference are measured
    assert {"ilqr_mpc_tau_decaying", "ilqr_flatness", "nmpc_flatness", "ilqr_mpc_flatness"} <= set(d["variants"])
    assert d["methods"]["ilqr_mpc"]["settings"]["tau_schedule"] == "paper_literal"
    assert d["variants"]["ilqr_mpc_tau_decaying"]["settings"]["tau_schedule"] == "decaying"


def test_methods_track_and_respect_bounds(result):
    d = json.loads(result[1])
    # the paper's iLQR-MPC asks for more than the bounds (its plans and first inputs): what reaches
    # the plant is clipped; SLSQP keeps its hard bounds itself
    assert d["methods"]["ilqr_mpc"]["max_command_violation"] > 0.1
    assert d["methods"]["nmpc"]["max_command_violation"] <= 1e-6
    for m, row in d["methods"].items():
        assert row["max_bound_violation"] <= 1e-9, m
        assert 0.0 < row["rmse_pos_m"] < 0.3, m      # zero-angle bias is O(cm), divergence is metres
        assert row["max_err_pos_m"] < 0.35, m
        assert row["solver_time_s"] > 0.0 and row["median_step_ms"] > 0.0
    for key in ("ilqr_flatness", "nmpc_flatness", "ilqr_mpc_flatness"):
        assert d["variants"][key]["rmse_pos_m"] < 0.02, key
    # the README's speed claim (1/175 to 1/207 over 20 s) is `offboard compare`'s figure, a benchmark;
    # here only an order of magnitude (89x beside another test worker on a 2-core EPYC, 214x alone):
    # a compiled iLQR-MPC that fell back to Python or lost its warm start would fail it
    ratio = d["methods"]["nmpc"]["solver_time_s"] / d["methods"]["ilqr_mpc"]["solver_time_s"]
    assert d["nmpc_over_ilqr_mpc_solver_time"] == pytest.approx(ratio)
    assert ratio >= 10.0, ratio


def test_files_exist_and_hold_the_numbers(result):
    _, out, _, folder = result
    d = json.loads(out)
    for name in FILES:
        p = folder / name
        assert p.is_file() and p.stat().st_size > 0, name
        if name.endswith(".png"):
            assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name
    assert json.loads((folder / "compare.json").read_text())["methods"] == d["methods"]
    with open(folder / "table1.csv") as f:
        rows = {r["row"]: r for r in csv.DictReader(f)}
    assert {"ilqr", "nmpc", "ilqr_mpc"} <= set(rows)
    for m in ("ilqr", "nmpc", "ilqr_mpc"):
        assert float(rows[m]["paper_runtime_s"]) == TABLE1_RUNTIME_S[m]
        assert float(rows[m]["solver_time_s"]) == pytest.approx(d["methods"][m]["solver_time_s"])
        assert float(rows[m]["rmse_pos_m"]) == pytest.approx(d["methods"][m]["rmse_pos_m"])
    md = (folder / "table1.md").read_text()
    assert "14.300" in md and "iLQR-MPC" in md


def test_bad_arguments_fail_loudly(tmp_path, capsys):
    assert compare.main(["--out", str(tmp_path), "--duration", "-1"]) == 2
    assert "duration" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        compare.main(["--json"])  # --out is required


def test_progress_bar_on_a_terminal_without_json(tmp_path):
    so, se = io.StringIO(), _Terminal()
    with redirect_stdout(so), redirect_stderr(se):
        rc = compare.main(["--out", str(tmp_path), "--duration", "1", "--no-variants"])
    assert rc == 0
    assert "100.0%" in se.getvalue()
    assert "| iLQR-MPC |" in so.getvalue()  # the Markdown table is printed


def test_progress_bar_writes_to_stderr(capsys):
    bar = compare._Progress(10)
    for _ in range(10):
        bar("ilqr")
    err = capsys.readouterr().err
    assert "100.0%" in err and err.endswith("\n")
