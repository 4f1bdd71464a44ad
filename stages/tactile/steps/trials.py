"""``tactile.trials@P``: read and validate the session logs into per-trial time series.

Outputs: trials.parquet (one row per kept trial: session file, trial id, the commanded case, the
event times in ns, the number of frames) and, over all kept trials' frames on the BioTac clock,
electrodes.npy (N, 2, 19) int16, pdc.npy (N, 2) int16, wrench.npy (N, 6) float64 (the object's
wrench averaged over each 10 ms frame, sensor frame), time_ns.npy (N,) int64 and
trial_row.npy (N,) int32 (the row of trials.parquet each frame belongs to).
"""

from __future__ import annotations

from pipeline import MFMError, stage


def read_one(job: dict) -> dict:
    """Worker: one session file (runs in a process of the executor)."""
    from stages.logs.reader import LogError
    from stages.tactile.trials import Ingest, Limits, read_session

    try:
        data, errors = read_session(job["path"], Ingest(**job["ingest"]), Limits(**job["limits"]))
    except LogError as e:
        return {"fatal": str(e)}
    if errors and job["mode"] == "fail":
        return {"fatal": str(errors[0])}
    return {"data": data, "errors": [str(e) for e in errors]}


@stage("tactile.trials", foreach=["ch2", "ch3"], inputs=["tactile.record@{item}"],
       params=["tactile.ingest", "tactile.trials"],
       outputs=["trials.parquet", "electrodes.npy", "pdc.npy", "wrench.npy", "time_ns.npy",
                "trial_row.npy"])
def trials(ctx) -> None:
    """Decode, validate and cut the session logs into trials."""
    import dataclasses

    import numpy as np
    import pyarrow as pa
    import pyarrow.parquet as pq

    from stages.tactile.trials import Ingest, Limits

    P = ctx.item
    folder = ctx.input(f"tactile.record@{P}", f"tactile/{P}")
    files = sorted(folder.glob("*.mcap"))
    if not files:
        raise MFMError(f"tactile.trials@{P}: no .mcap files in {folder}")
    t = ctx.params.table("tactile.trials")
    if t["on_bad_trial"] not in ("fail", "quarantine"):
        raise MFMError(f"tactile.trials.on_bad_trial = {t['on_bad_trial']!r}: expected "
                       f"\"fail\" or \"quarantine\"")
    ingest = dataclasses.asdict(Ingest.from_params(ctx.params.table("tactile.ingest")))
    limits = dataclasses.asdict(Limits(max_gap_s=t["max_gap_s"], max_force_n=t["max_force_n"]))
    jobs = [{"path": str(f), "ingest": ingest, "limits": limits, "mode": t["on_bad_trial"]}
            for f in files]
    results = ctx.map(read_one, jobs, desc=f"tactile.trials@{P}")
    fatal = [r["fatal"] for r in results if "fatal" in r]
    if fatal:
        raise MFMError(fatal[0] + (f" (and {len(fatal) - 1} more files)" if len(fatal) > 1
                                   else ""))
    rows, parts, dropped, messages = [], [], [], 0
    for r in results:
        d = r["data"]
        base = len(rows)
        rows += d.rows
        parts.append((d.electrodes, d.pdc, d.wrench, d.time_ns, d.trial_row + base))
        dropped += d.dropped
        messages += d.messages
        for e in r["errors"]:
            ctx.log.warning("quarantined: %s", e)
    total = len(rows) + len(dropped)
    if total and len(dropped) / total > t["max_bad_fraction"]:
        raise MFMError(f"tactile.trials@{P}: {len(dropped)} of {total} trials are bad, more than "
                       f"tactile.trials.max_bad_fraction = {t['max_bad_fraction']}; first: "
                       f"{dropped[0]['file']} trial {dropped[0]['trial']}: {dropped[0]['reason']}")
    if not rows:
        raise MFMError(f"tactile.trials@{P}: no usable trial in {len(files)} files")
    out = ctx.out
    for name, k in (("electrodes", 0), ("pdc", 1), ("wrench", 2), ("time_ns", 3),
                    ("trial_row", 4)):
        np.save(out / f"{name}.npy", np.concatenate([p[k] for p in parts]))
    pq.write_table(pa.Table.from_pylist(rows), out / "trials.parquet", compression="zstd")
    ctx.metrics({"files": len(files), "trials": len(rows), "dropped": len(dropped),
                 "dropped_trials": dropped, "messages": messages,
                 "frames": int(sum(len(p[3]) for p in parts))})
