"""Real presses against a force/torque reference: the force network's direction and magnitude.

A press recording (``mfm ingest``, experiment "presses"; docs/ingest.md) holds each BioTac's
frames, the reference sensor's wrench (the load applied to it, in its own frame) and the
contacts found in it, each with the no-contact window before it. Per finger: every frame of a
contact is tared by its own window (BioTac baselines drift; ../shared/facts/biotac.md), the
reference is averaged over the frame's 10 ms and tared by the same window, and frames whose
reference is below ``min_force_n`` (L1, as the network's training data dropped) or whose tared
PDC is at the network's gate are left out. The two sensors' frames differ by an unknown
rotation: it is fitted (Kabsch) on one half of the contacts (even-numbered) and the errors are
measured on the other half; both sign conventions of the reference (the force applied to the
sensor is the force on the fingertip, or its opposite) are fitted and reported. Beside the
network: the simplest baseline, the fitting half's mean direction for every test frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.logs.reader import FAST, LogError, decode_generic, scan_mcap

WRENCH, EVENTS = "/ft/wrench", "/press/events"


@dataclass
class PressLog:
    path: Path
    fingers: list[str]
    frames: dict[str, dict[str, np.ndarray]]     # finger -> time, electrodes (n,19), pdc (n,)
    no_contact: dict[str, dict[str, np.ndarray]]  # finger -> the separate no-contact recording
    wrench_t: np.ndarray
    wrench: np.ndarray                          # (m, 6)
    contacts: list[dict]                        # id, finger, start, end, tare (a, b) or None
    meta: dict


def _decode(scan, topic: str) -> dict[str, np.ndarray]:
    td = scan.topics[topic]
    fast = FAST.get(td.schema)
    out = fast(td.payloads) if fast else None
    if out is None:
        msgs = decode_generic(td.schema, scan.schemas[td.schema], td.payloads)
        if td.schema == "mfm_msgs/msg/BioTac":
            out = {"electrodes": np.array([m.electrodes for m in msgs], np.int64),
                   "pdc": np.array([m.pdc for m in msgs], np.int64)}
        else:
            out = {"wrench": np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z,
                                        m.wrench.torque.x, m.wrench.torque.y, m.wrench.torque.z]
                                       for m in msgs], float).reshape(-1, 6)}
    out["time"] = td.log_time
    return out


def read_presses(path: str | Path) -> PressLog:
    """Read a press recording; a LogError names what is wrong."""
    path = Path(path)
    scan = scan_mcap(path)
    if scan.damage():
        raise LogError(path, scan.damage())
    meta = dict(scan.metadata.get("presses", {}))
    if "fingers" not in meta:
        raise LogError(path, "no 'presses' metadata record with 'fingers' (expected a press "
                             "recording written by mfm ingest)")
    fingers = json.loads(meta["fingers"])
    for t in [*(f"/biotac/{f}" for f in fingers), WRENCH, EVENTS]:
        if t not in scan.topics:
            raise LogError(path, "missing topic", topic=t)
    frames = {f: _decode(scan, f"/biotac/{f}") for f in fingers}
    nc = {f: _decode(scan, f"/biotac/{f}/no_contact") for f in fingers
          if f"/biotac/{f}/no_contact" in scan.topics}
    w = _decode(scan, WRENCH)
    td = scan.topics[EVENTS]
    by_id: dict[int, dict] = {}
    for ev in decode_generic(td.schema, scan.schemas[td.schema], td.payloads):
        t = ev.header.stamp.sec * 1_000_000_000 + ev.header.stamp.nanosec
        c = by_id.setdefault(int(ev.contact_id), {"id": int(ev.contact_id),
                                                  "finger": ev.finger})
        c[ev.event] = t
    contacts = []
    for cid in sorted(by_id):
        c = by_id[cid]
        if "contact_start" not in c or "contact_end" not in c:
            raise LogError(path, "contact without its start or end", topic=EVENTS, trial=cid)
        tare = ((c["no_contact_start"], c["no_contact_end"]) if "no_contact_start" in c
                and "no_contact_end" in c else None)
        contacts.append({"id": cid, "finger": c["finger"], "start": c["contact_start"],
                         "end": c["contact_end"], "tare": tare})
    return PressLog(path, fingers, frames, nc, w["time"], w["wrench"], contacts, meta)


def fit_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The proper rotation R minimising sum |R a_i - b_i|^2 (Kabsch), a and b (n, 3)."""
    h = a.T @ b
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(vt.T @ u.T)) or 1.0
    return vt.T @ np.diag([1.0, 1.0, d]) @ u.T


def angle_deg(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angles between the rows of u and v, degrees."""
    nu = np.linalg.norm(u, axis=1)
    nv = np.linalg.norm(v, axis=1)
    c = np.einsum("ij,ij->i", u, v) / np.maximum(nu * nv, 1e-300)
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


def contact_frames(log: PressLog, finger: str, min_force_n: float, pdc_gate: float,
                   frame_s: float = 0.01) -> tuple[dict, list[str]]:
    """Tared electrodes, tared PDC and the tared reference of every usable frame of the
    finger's contacts; notes on contacts left out."""
    fr = log.frames[finger]
    t, el, pdc = fr["time"], fr["electrodes"].astype(float), fr["pdc"].astype(float)
    wt, wf = log.wrench_t, log.wrench[:, :3]
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(wf, axis=0)])
    frame_ns = int(frame_s * 1e9)
    out = {k: [] for k in ("electrodes", "pdc", "reference", "contact")}
    notes = []
    fallback = log.no_contact.get(finger)
    prev_window = None
    for c in log.contacts:
        if c["tare"] is not None:
            prev_window = c["tare"]
        if c["finger"] != finger:
            continue
        win = c["tare"]
        if win is None and (fallback is None or prev_window is None):
            notes.append(f"contact {c['id']}: no no-contact window before it (left out)")
            continue
        if win is not None:
            a, b = np.searchsorted(t, win)
            if b - a < 1:
                notes.append(f"contact {c['id']}: no BioTac frame in its no-contact window")
                continue
            e0, p0 = el[a:b].mean(axis=0), pdc[a:b].mean()
        else:       # the separate no-contact recording, the force's last window
            e0, p0 = fallback["electrodes"].mean(axis=0), fallback["pdc"].mean()
            notes.append(f"contact {c['id']}: tared from the no-contact recording")
        fw = win if win is not None else prev_window
        wa, wb = np.searchsorted(wt, fw)
        if wb - wa < 1:
            notes.append(f"contact {c['id']}: no force sample in its no-contact window")
            continue
        f0 = wf[wa:wb].mean(axis=0)
        i0, i1 = np.searchsorted(t, [c["start"], c["end"]])
        ti = t[i0:i1]
        lo = np.searchsorted(wt, ti - frame_ns, side="right")
        hi = np.searchsorted(wt, ti, side="right")
        ok = hi > lo
        ref = np.where(ok[:, None], (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)[:, None]
                       - f0, 0.0)
        pt = pdc[i0:i1] - p0
        use = ok & (np.abs(ref).sum(axis=1) >= min_force_n) & (pt > pdc_gate)
        out["electrodes"].append(el[i0:i1][use] - e0)
        out["pdc"].append(pt[use])
        out["reference"].append(ref[use])
        out["contact"].append(np.full(int(use.sum()), c["id"]))
    cat = {k: (np.concatenate(v) if v else np.zeros((0, 19) if k == "electrodes" else (
        (0, 3) if k == "reference" else (0,)))) for k, v in out.items()}
    return cat, notes


def evaluate(force: np.ndarray, reference: np.ndarray, contact: np.ndarray) -> dict:
    """Both sign conventions: the rotation fitted on the even-numbered contacts' frames, the
    errors on the odd-numbered ones; the network beside the fitting half's mean direction."""
    ids = np.unique(contact)
    fit_ids = ids[::2]
    fit = np.isin(contact, fit_ids)
    test = ~fit
    out = {"contacts_fit": int(len(fit_ids)), "contacts_test": int(len(ids) - len(fit_ids)),
           "frames_fit": int(fit.sum()), "frames_test": int(test.sum())}
    if fit.sum() < 3 or test.sum() < 1:
        out["note"] = "too few contacts to fit on one half and test on the other"
        return out
    conv = {}
    for name, s in (("as_recorded", 1.0), ("flipped", -1.0)):
        ref = s * reference
        unit = ref / np.linalg.norm(ref, axis=1, keepdims=True)
        r = fit_rotation(unit[fit], force[fit] / np.maximum(
            np.linalg.norm(force[fit], axis=1, keepdims=True), 1e-12))
        rref = ref @ r.T
        err = angle_deg(force[test], rref[test])
        fit_err = angle_deg(force[fit], rref[fit])
        mean_dir = rref[fit].mean(axis=0)
        base = angle_deg(np.broadcast_to(mean_dir, rref[test].shape), rref[test])
        ratio = np.linalg.norm(force[test], axis=1) / np.linalg.norm(rref[test], axis=1)
        conv[name] = {
            "rotation": np.round(r, 6).tolist(),
            "fit_median_deg": float(np.median(fit_err)),
            "median_deg": float(np.median(err)), "mean_deg": float(err.mean()),
            "p90_deg": float(np.percentile(err, 90)),
            "baseline_mean_direction_median_deg": float(np.median(base)),
            "magnitude_ratio_median": float(np.median(ratio)),
        }
    out["conventions"] = conv
    out["better_fit"] = min(conv, key=lambda k: conv[k]["fit_median_deg"])
    return out
