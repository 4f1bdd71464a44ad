"""The report's provenance: the code version, the inputs' keys and hashes, the raw logs'
dates."""

from __future__ import annotations

import json
from pathlib import Path

from pipeline.hashing import code_version
from pipeline.lockfile import OUTPUT_PACKAGES


def provenance(ctx, inputs: list[str]) -> dict:
    """What the report was made from: its inputs' keys and output hashes (as the engine hands
    them to the stage, ``ctx.upstream``: this run's, a sweep variant's own), the code version,
    the raw logs' first dates, the environment."""
    import hashlib

    stages = {}
    env = {}
    for name in inputs:
        e = ctx.upstream.get(name)
        if e:
            stages[name] = {"key": e.get("key"), "outputs_hash": e.get("outputs_hash")}
            env = env or e.get("env", {})
    digest = hashlib.sha256(json.dumps(stages, sort_keys=True).encode()).hexdigest()
    # what the engine keyed this stage on (deps=[CODE_VERSION]): the checkout of this file
    version = code_version(Path(__file__).resolve().parent)
    raw = {n: s["outputs_hash"] for n, s in stages.items() if ".record" in n}
    return {"profile": ctx.profile, "code_version": version, "lock_hash_inputs": digest,
            "raw_data_hashes": raw, "raw_log_dates": _log_dates(ctx),
            "environment": {k: env.get(k) for k in ("python", "platform", "cpu", *OUTPUT_PACKAGES)
                            if k in env},
            "upstream": stages}


def _log_dates(ctx) -> dict:
    """The first message time of each raw-log folder (from the files' summary sections)."""
    from datetime import UTC, datetime

    from mcap.reader import make_reader

    out = {}
    for name, rel in (("tactile.record@ch2", "tactile/ch2"), ("tactile.record@ch3", "tactile/ch3"),
                      ("dlo.record@post", "dlo/post"), ("dlo.record@cleat", "dlo/cleat")):
        folder = ctx.input(name, rel)
        first = None
        for path in sorted(folder.glob("*.mcap")):
            with open(path, "rb") as f:
                try:
                    st = make_reader(f).get_summary().statistics
                except Exception:  # noqa: BLE001 - a damaged file: the trials stage reports it
                    continue
            if st and (first is None or st.message_start_time < first):
                first = st.message_start_time
        out[name] = (datetime.fromtimestamp(first / 1e9, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
                     if first is not None else "unknown")
    return out
