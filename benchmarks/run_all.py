"""`make bench`: run every benchmarks/bench_*.py and collect their JSON in one document."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> int:
    results, failed = {}, []
    for script in sorted(HERE.glob("bench_*.py")):  # each writes results/<name>.json too
        print(f"== {script.name}", file=sys.stderr, flush=True)
        r = subprocess.run([sys.executable, str(script), *sys.argv[1:]], capture_output=True,
                           text=True)
        if r.returncode != 0:
            failed.append(script.name)
            print(r.stdout + r.stderr, file=sys.stderr)
            continue
        results[script.stem] = json.loads(r.stdout)
    out = HERE / "results" / "all.json"
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(results, indent=1, sort_keys=True) + "\n")
    print(json.dumps(results, indent=1, sort_keys=True))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
