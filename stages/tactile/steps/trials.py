"""``tactile.trials@P``: read and validate the session logs into per-trial time series.

Outputs: trials.parquet (one row per kept trial: session file, trial id, the commanded case, the
event times in ns, the number of frames, the BioTac fields its recording lacks) and, over all
kept trials' frames on the BioTac clock, electrodes.npy (N, 2, 19) int16, pdc.npy (N, 2) int16,
wrench.npy (N, 6) float64 (the object's wrench averaged over each 10 ms frame, sensor frame),
time_ns.npy (N,) int64 and trial_row.npy (N,) int32 (the row of trials.parquet each frame
belongs to).
"""

from __future__ import annotations

import re

from pipeline import MFMError, stage

SESSION_NAME = re.compile(r"session-(\d+)\.mcap$")


def read_one(job: dict) -> dict:
    """Worker: one session file (runs in a process of the executor)."""
    import hashlib

    from stages.logs.reader import LogError
    from stages.tactile.trials import Ingest, Limits, read_session

    with open(job["path"], "rb") as f:
        digest = hashlib.file_digest(f, "sha256").hexdigest()
    try:
        data, errors = read_session(job["path"], Ingest(**job["ingest"]), Limits(**job["limits"]))
    except LogError as e:
        return {"fatal": str(e), "sha256": digest}
    if errors and job["mode"] == "fail":
        return {"fatal": str(errors[0]), "sha256": digest}
    return {"data": data, "errors": [str(e) for e in errors], "sha256": digest}


def check_sessions(folder, files: list, results: list[dict], expected: int,
                   protocol: str | None = None, contact_angle_deg: float | None = None) -> None:
    """The session files are the protocol's sessions, each once: the name, the file's session
    metadata and its trial events agree on the session number; the metadata's protocol is the
    folder's and its contact angle the protocol's (a Chapter 2 session copied among Chapter
    3's); no two files are the same recording; sessions 1..expected are all there and no other.
    Raises an MFMError naming the files."""
    by_hash: dict[str, str] = {}
    by_session: dict[int, str] = {}
    problems: list[str] = []
    for path, r in zip(files, results, strict=True):
        name = path.name
        if r["sha256"] in by_hash:
            problems.append(f"{name} is byte for byte the same file as {by_hash[r['sha256']]} "
                            f"(a copied session would put the same trials in two folds)")
            continue
        by_hash[r["sha256"]] = name
        d = r.get("data")
        if d is None:
            continue
        problems += _protocol_problems(name, d.session_meta, protocol, contact_angle_deg)
        ids = _session_numbers(name, d, problems)
        numbers = {n for _w, n in ids}
        if len(numbers) > 1:
            problems.append(f"{name}: the session number differs between "
                            + ", ".join(f"the {w} ({n})" for w, n in sorted(ids)))
            continue
        if not numbers:
            continue
        n = numbers.pop()
        if n in by_session:
            problems.append(f"{name} and {by_session[n]} are both session {n}")
        else:
            by_session[n] = name
    if not problems and by_session:
        missing = [n for n in range(1, expected + 1) if n not in by_session]
        extra = sorted(n for n in by_session if not 1 <= n <= expected)
        if missing:
            problems.append(f"session(s) {', '.join(map(str, missing))} missing (expected "
                            f"sessions 1-{expected}, tactile.protocol.*.sessions; found "
                            f"{', '.join(by_session[n] for n in sorted(by_session))})")
        if extra:
            problems.append(f"session(s) {', '.join(map(str, extra))} beyond the protocol's "
                            f"{expected} ({', '.join(by_session[n] for n in extra)})")
    if problems:
        raise MFMError(f"{folder}: " + "; ".join(problems))


def _session_numbers(name: str, d, problems: list[str]) -> set[tuple[str, int]]:
    """Where a session file says which session it is: its name, its metadata, its events."""
    ids = set()
    m = SESSION_NAME.search(name)
    if m:
        ids.add(("file name", int(m.group(1))))
    meta = d.session_meta.get("session")
    if meta is not None:
        try:
            ids.add(("session metadata", int(meta)))
        except ValueError:
            problems.append(f"{name}: session metadata {meta!r} is not a number")
    if len(d.event_sessions) > 1:
        problems.append(f"{name}: its trial events name several sessions "
                        f"({', '.join(map(str, d.event_sessions))}); expected one")
    elif d.event_sessions:  # TrialEvent.session is 0-based (docs/raw-logs.md)
        ids.add(("trial events (0-based + 1)", d.event_sessions[0] + 1))
    return ids


def _protocol_problems(name: str, meta: dict, protocol: str | None,
                       contact_angle_deg: float | None) -> list[str]:
    out = []
    stated = meta.get("protocol")
    if protocol is not None and stated is not None and stated != protocol:
        out.append(f"{name}: its metadata says protocol {stated}, but it lies in the {protocol} "
                   f"folder (a session of the other chapter copied here?)")
    angle = meta.get("contact_angle_deg")
    if contact_angle_deg is not None and angle not in (None, "", "none"):
        try:
            ok = abs(float(angle) - contact_angle_deg) <= 0.5
        except ValueError:
            ok = False
        if not ok:
            out.append(f"{name}: its metadata says contact_angle_deg = {angle}, but the "
                       f"protocol's is {contact_angle_deg:g} "
                       f"(tactile.protocol.{protocol}.contact_angle_deg)")
    return out


@stage("tactile.trials", foreach=["ch2", "ch3"], inputs=["tactile.record@{item}"],
       params=["tactile.ingest", "tactile.trials", "tactile.protocol.{item}.sessions",
               "tactile.protocol.{item}.contact_angle_deg"],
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
    check_sessions(folder, files, results, int(ctx.params[f"tactile.protocol.{P}.sessions"]),
                   P, float(ctx.params[f"tactile.protocol.{P}.contact_angle_deg"]))
    rows, parts, dropped, messages, absent = [], [], [], 0, {}
    for r in results:
        d = r["data"]
        base = len(rows)
        rows += d.rows
        parts.append((d.electrodes, d.pdc, d.wrench, d.time_ns, d.trial_row + base))
        dropped += d.dropped
        messages += d.messages
        for e in r["errors"]:
            ctx.log.warning("quarantined: %s", e)
        if d.rows and d.rows[0]["absent_fields"]:
            absent[d.rows[0]["session_file"]] = d.rows[0]["absent_fields"]
            ctx.log.warning("%s: the recording has no %s (written as 0; the trials table's "
                            "absent_fields says so to the stages that read them)",
                            d.rows[0]["session_file"], d.rows[0]["absent_fields"])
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
                 "frames": int(sum(len(p[3]) for p in parts)), "absent_fields": absent})
