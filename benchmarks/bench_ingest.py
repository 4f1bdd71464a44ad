"""`mfm ingest` on text tables: peak memory against file size, and how soon a bad row stops it.

A press recording as a lab exports it (tests/ingest_fixtures.py's table layout: 3 fingers x 19
electrodes and PDC in biotac.csv, the force in force.txt, the same rows; 100 Hz stated) at
three sizes, each ingested (``--dry-run``: read, checked, written to artifacts/tmp, read back)
in a fresh process whose peak RSS is read with getrusage. The named baseline, measured in the
same run on the same files: a process that only reads the table's text into memory
(``f.read().splitlines()``, what the reader did before it streamed). Then the largest table
with garbage on row 2: the error's time and peak memory against the clean run's.
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from common import REPO, mfm_command, write_result

SIZES = (20_000, 80_000, 320_000)
MAPPING = """kind = "table"
experiment = "presses"
source = "benchmark"
name = "bench"

[time]
rate_hz = 100.0

""" + "".join(f"""[[biotac]]
name = "{f}"
file = "biotac.csv"
electrodes = "{f}_e{{k}}"
pdc = "{f}_pdc"

""" for f in ("ff", "mf", "th")) + """[wrench]
file = "force.txt"
force = ["Fx", "Fy", "Fz"]
sign = "applied"

[trials]
from = "force"
threshold = 0.5
"""


def make_tables(folder: Path, rows: int, garbage: bool = False) -> int:
    """Presses of 1 s every 2 s on all fingers; returns the bytes written."""
    rng = np.random.default_rng(0)
    folder.mkdir(parents=True)
    t = np.arange(rows) / 100.0
    press = (np.sin(np.pi * (t % 2.0)) ** 2) * ((t % 2.0) < 1.0)
    cols = [f"{f}_e{k}" for f in ("ff", "mf", "th") for k in range(1, 20)] + \
        [f"{f}_pdc" for f in ("ff", "mf", "th")]
    with open(folder / "biotac.csv", "w") as fh, open(folder / "force.txt", "w") as ff:
        fh.write(",".join(cols) + "\n")
        ff.write("Fx Fy Fz\n")
        for a in range(0, rows, 10_000):
            b = min(rows, a + 10_000)
            base = rng.uniform(2200, 3200, (1, 57)).round()
            el = base - 600 * press[a:b, None] + rng.normal(0, 5, (b - a, 57))
            pdc = 2000 + 200 * press[a:b, None] + rng.normal(0, 2, (b - a, 3))
            body = np.hstack([el, pdc]).round().astype(int)
            lines = [",".join(map(str, r)) for r in body]
            if garbage and a == 0:
                lines[0] = lines[0].replace(",", ",x", 1)
            fh.write("\n".join(lines) + "\n")
            f = np.stack([0.1 * press[a:b], 0.2 * press[a:b], 3.0 * press[a:b]], axis=1)
            ff.write("\n".join(" ".join(f"{v:.5f}" for v in r) for r in f) + "\n")
    return sum(p.stat().st_size for p in folder.iterdir())


def peak_of(cmd: list[str], cwd: Path) -> tuple[float, float, int]:
    """(peak RSS in MB, wall seconds, exit code) of one fresh process."""
    t0 = time.perf_counter()
    pid = os.fork()
    if pid == 0:
        os.chdir(cwd)
        fd = os.open(os.devnull, os.O_WRONLY)
        os.dup2(fd, 1)
        os.dup2(fd, 2)
        os.execvp(cmd[0], cmd)
    _, status, usage = os.wait4(pid, 0)
    return usage.ru_maxrss / 1024, time.perf_counter() - t0, os.waitstatus_to_exitcode(status)


def main() -> int:
    rows_out = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        ws = d / "ws"
        ws.mkdir()
        (ws / "params.toml").write_text((REPO / "params.toml").read_text())
        (ws / "stages").symlink_to(REPO / "stages")
        (d / "map.toml").write_text(MAPPING)
        for rows in SIZES:
            src = d / f"t{rows}"
            size = make_tables(src, rows)
            peak, wall, rc = peak_of([*mfm_command(), "ingest", str(src), "--map",
                                      str(d / "map.toml"), "--dry-run", "-j", "1"], ws)
            if rc != 0:
                print(f"bench_ingest: the ingest of {rows} rows failed", file=sys.stderr)
                return 1
            base, _, _ = peak_of([sys.executable, "-c",
                                  f"open({str(src / 'biotac.csv')!r}).read().splitlines()"], ws)
            rows_out.append({"rows": rows, "file_mb": round(size / 1e6, 1),
                             "ingest_peak_mb": round(peak, 1), "ingest_s": round(wall, 2),
                             "read_text_peak_mb": round(base, 1),
                             "peak_ratio_to_read_text": round(peak / base, 2)})
        big = SIZES[-1]
        bad = d / "bad"
        make_tables(bad, big, garbage=True)
        peak, wall, rc = peak_of([*mfm_command(), "ingest", str(bad), "--map",
                                  str(d / "map.toml"), "--dry-run", "-j", "1"], ws)
        clean = rows_out[-1]
    slope = (rows_out[-1]["ingest_peak_mb"] - rows_out[0]["ingest_peak_mb"]) / (
        rows_out[-1]["file_mb"] - rows_out[0]["file_mb"])
    write_result("bench_ingest", {
        "sizes": rows_out,
        "peak_mb_per_file_mb": round(slope, 2),
        "bad_row_2": {"rows": big, "exit": rc, "peak_mb": round(peak, 1),
                      "seconds": round(wall, 2),
                      "peak_ratio_to_clean": round(peak / clean["ingest_peak_mb"], 2),
                      "time_ratio_to_clean": round(wall / clean["ingest_s"], 3)},
        "note": "peak RSS of one fresh process (getrusage); the baseline reads the table's text "
                "whole, as the reader did before it streamed",
    })
    return 0


if __name__ == "__main__":
    resource.setrlimit(resource.RLIMIT_CORE, (0, 0))
    sys.exit(main())
