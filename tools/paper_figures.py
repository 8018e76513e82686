"""Regenerate docs/figures/ (used by docs/paper-reproduction.md) from `offboard compare`.

Runs the full comparison (paper rows on the zero-angle reference, plus variants), then the paper
rows on the flatness reference, in subprocesses through the CLI, and copies the PNGs, the
Markdown table and the JSON into docs/figures/. Usage: python tools/paper_figures.py
"""
from __future__ import annotations

import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DEST = ROOT / "docs" / "figures"
PNGS = ("fig2_position.png", "fig3_attitude.png", "fig4_inputs.png", "helix_3d.png")


def _compare(out: Path, *extra: str) -> float:
    t0 = time.perf_counter()
    with open(out / "stdout.json", "w") as f:
        subprocess.run([sys.executable, "-m", "offboard.cli", "compare", "--out", str(out), "--json", *extra],
                       check=True, stdout=f, cwd=ROOT)
    return time.perf_counter() - t0


def main() -> int:
    DEST.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as tmp:
        zero = Path(tmp) / "zero_angle"
        flat = Path(tmp) / "flatness"
        zero.mkdir()
        flat.mkdir()
        wall = _compare(zero)
        print(f"offboard compare (zero-angle, with variants): {wall:.1f} s wall")
        for name in PNGS:
            shutil.copy(zero / name, DEST / name)
        shutil.copy(zero / "table1.md", DEST / "table1.md")
        shutil.copy(zero / "compare.json", DEST / "compare.json")
        wall = _compare(flat, "--reference", "flatness", "--no-variants")
        print(f"offboard compare --reference flatness --no-variants: {wall:.1f} s wall")
        for name in PNGS[:2]:
            shutil.copy(flat / name, DEST / name.replace(".png", "_flatness.png"))
    print(f"wrote {DEST}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
