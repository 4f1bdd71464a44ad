"""`mfm status` against `dvc status` on the same 2,000 files (issue 17; the aim: at least 5x).

DVC is not a project dependency: it is installed into a venv of this benchmark's own
(benchmarks/.venv-dvc, git-ignored; created on the first run, from PyPI). Both tools track the
same output: one stage whose command writes 2,000 files of 250 kB (500 MB) into a folder. Each
workspace is built once, then its status is timed warm (stat caches filled, files in the page
cache), interleaved, median of 7, as the command a user types (interpreter start-up
included). Usage: python benchmarks/bench_dvc.py [--files N] [--size BYTES]
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
import venv
from pathlib import Path

from common import REPO, mfm_command, write_result

sys.path.insert(0, str(REPO))
VENV = REPO / "benchmarks" / ".venv-dvc"
MAKE = """
import os, random, sys
n, size = int(sys.argv[1]), int(sys.argv[2])
out = sys.argv[3]
os.makedirs(out, exist_ok=True)
rng = random.Random(0)
for j in range(n):
    with open(os.path.join(out, f"f{j:04d}.bin"), "wb") as f:
        f.write(rng.randbytes(size))
"""
MFM_STAGE = """
import subprocess, sys
from pipeline import stage

@stage("big", outputs=["data/"])
def big(ctx):
    subprocess.run([sys.executable, "make.py", "{n}", "{size}", str(ctx.out / "data")],
                   check=True, cwd=ctx.root)
"""


def dvc_bin() -> Path:
    exe = VENV / "bin" / "dvc"
    if not exe.exists():
        print("bench_dvc: installing dvc into benchmarks/.venv-dvc (once)", file=sys.stderr)
        venv.create(VENV, with_pip=True)
        subprocess.run([str(VENV / "bin" / "python"), "-m", "pip", "install", "--quiet", "dvc"],
                       check=True)
    return exe


def timed(cmd: list[str], cwd: Path, env: dict | None = None) -> float:
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    dt = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed in {cwd}:\n{r.stdout}\n{r.stderr}")
    return dt


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--files", type=int, default=2000)
    ap.add_argument("--size", type=int, default=250_000)
    args = ap.parse_args()
    dvc = str(dvc_bin())
    version = subprocess.run([dvc, "--version"], capture_output=True, text=True).stdout.strip()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    env["PYTHONPATH"] = str(REPO)
    denv = {**env, "DVC_NO_ANALYTICS": "1"}
    with tempfile.TemporaryDirectory(prefix="mfm-bench-dvc-") as d:
        root = Path(d)
        dw, mw = root / "dvc", root / "mfm"
        for w in (dw, mw):
            w.mkdir()
            (w / "make.py").write_text(MAKE)
        # DVC: a pipeline stage with the folder as its output
        timed([dvc, "init", "--no-scm", "-q"], dw, denv)
        (dw / "dvc.yaml").write_text(textwrap.dedent(f"""\
            stages:
              big:
                cmd: {sys.executable} make.py {args.files} {args.size} data
                deps: [make.py]
                outs: [data]
            """))
        timed([dvc, "repro", "-q"], dw, denv)
        # mfm: the same output from one stage
        (mw / "bench").mkdir()
        (mw / "bench" / "__init__.py").write_text("")
        (mw / "bench" / "stages.py").write_text(MFM_STAGE.format(n=args.files, size=args.size))
        (mw / "params.toml").write_text('[mfm]\nregistry = "bench.stages"\n')
        mfm = mfm_command()
        timed([*mfm, "run"], mw, env)
        timed([dvc, "status", "-q"], dw, denv), timed([*mfm, "status", "-q"], mw, env)  # warm
        t_dvc, t_mfm = [], []
        for _ in range(7):
            t_dvc.append(timed([dvc, "status", "-q"], dw, denv))
            t_mfm.append(timed([*mfm, "status", "-q"], mw, env))
    md, mm = statistics.median(t_dvc), statistics.median(t_mfm)
    write_result("bench_dvc", {
        "benchmark": "dvc", "cpus": os.cpu_count(), "dvc": version,
        "files": args.files, "megabytes": round(args.files * args.size / 1e6),
        "dvc_status_s": round(md, 3), "mfm_status_s": round(mm, 3),
        "mfm_faster_by": round(md / mm, 1), "at_least_5x": md / mm >= 5})


if __name__ == "__main__":
    main()
