"""The smoke profile's output hashes per CPU kind (tests/smoke_manifest.json), and the check of a
fresh smoke run against them (tests/report/test_smoke_pipeline.py).

A CPU kind is the model name and the vector instruction sets the lock records (the engine's own
``lockfile.cpu_kind``). On a kind the manifest holds, every stage's outputs must be those bytes;
on a kind it does not hold yet, the run is compared with the kinds it holds and the comparison
is said (which stages hold, which differ), so every new CPU kind the suite meets is checked.
Left out: the report (its provenance names every stage's key, which changes with any code
change) and, without the checkpoint, what depends on it.

When a change is meant to change outputs, refresh the manifest from a smoke workspace of this
commit (the suite's own, or `make smoke`):

    python tests/smoke_manifest.py --write PATH/TO/WORKSPACE
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
MANIFEST = HERE / "smoke_manifest.json"
LEFT_OUT = {"report"}
NEEDS_CHECKPOINT = {"tactile.force_benchmark@ch3", "tactile.presses"}


def kind_of(env: dict | None) -> str:
    sys.path.insert(0, str(HERE.parent))
    from pipeline.lockfile import cpu_kind

    k = cpu_kind(env)
    return "unknown" if k is None else f"{k[0]} [{' '.join(k[1])}]"


def packages(lock: dict) -> dict[str, str]:
    """{distribution: version} the lock's stages ran with (the lock's environment; the first
    stage that records one wins: one run installs one set)."""
    sys.path.insert(0, str(HERE.parent))
    from pipeline.lockfile import OUTPUT_PACKAGES

    for e in sorted(lock["stages"].items()):
        env = e[1].get("env")
        if env:
            return {d: env[d] for d in OUTPUT_PACKAGES if env.get(d)}
    return {}


def drift(lock: dict, kind: str) -> list[str]:
    """The packages whose version differs from those the manifest's entry for ``kind`` was made
    with, said as "name recorded -> now" (empty when none does or the entry records none)."""
    want = load()["kinds"].get(kind, {}).get("packages") or {}
    if not want:
        return []
    have = packages(lock)
    return [f"{d} {want.get(d, 'absent')} -> {have.get(d, 'absent')}"
            for d in sorted(set(want) | set(have)) if want.get(d) != have.get(d)]


def observed(lock: dict) -> tuple[str, dict[str, str], dict[str, str]]:
    """(CPU kind, {stage: outputs hash}, {stage: isa}) of a smoke workspace's lock."""
    stages = lock["stages"]
    kinds = {kind_of(e.get("env")) for e in stages.values() if e.get("env")}
    hashes = {n: e["outputs_hash"] for n, e in sorted(stages.items()) if n not in LEFT_OUT}
    isas = {n: (e.get("params") or {}).get("isa", "?") for n, e in stages.items()}
    return (kinds.pop() if len(kinds) == 1 else "mixed: " + "; ".join(sorted(kinds)), hashes,
            isas)


def load() -> dict:
    return json.loads(MANIFEST.read_text()) if MANIFEST.exists() else {"kinds": {}}


def compare(lock: dict, checkpoint: bool) -> tuple[str, dict[str, list[str]], str | None]:
    """(this run's CPU kind, {kind: stages that differ from it}, None or the kind that must
    match byte for byte)."""
    kind, hashes, _ = observed(lock)
    skip = set() if checkpoint else NEEDS_CHECKPOINT
    out = {}
    for k, entry in load()["kinds"].items():
        want = entry["stages"]
        out[k] = sorted(n for n in set(want) | set(hashes)
                        if n not in skip and want.get(n) != hashes.get(n))
    return kind, out, (kind if kind in out else None)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, metavar="WORKSPACE",
                    help="record this smoke workspace's hashes for its CPU kind")
    args = ap.parse_args()
    if not args.write:
        print(json.dumps(load(), indent=1, sort_keys=True))
        return 0
    lock = json.loads((args.write / "artifacts" / "mfm.lock").read_text())
    if lock.get("profile") != "smoke":
        print(f"{args.write}: its last run was {lock.get('profile')!r}, not smoke",
              file=sys.stderr)
        return 2
    kind, hashes, isas = observed(lock)
    doc = load()
    doc["kinds"][kind] = {"stages": hashes, "isa": sorted(set(isas.values())),
                          "packages": packages(lock)}
    MANIFEST.write_text(json.dumps(doc, indent=1, sort_keys=True) + "\n")
    print(f"smoke manifest: {len(hashes)} stages recorded for {kind}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
