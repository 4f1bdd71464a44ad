"""Real presses against a force/torque reference: the force network's direction and magnitude.

A press recording (``mfm ingest``, experiment "presses"; docs/ingest.md) holds each BioTac's
frames, the reference sensor's wrench (the load applied to it, in its own frame), the contacts
found in it (each with the no-contact window before it, where one lies there) and, where the
lab recorded one, a separate no-contact recording per finger. Real recordings have warts the
testbed's do not, and every step below decides from the data what it can use and says so:

- **Tare, per contact** (BioTac baselines drift 50-400 counts within a session; docs/sources.md,
  BioTac 3): the contact's own no-contact window when the evidence says it is one (the force
  within ``min_force_n`` (L1) of the recording's rest level, the electrodes within the drift
  of the no-contact recording where there is one); otherwise the no-contact recording for the
  electrodes and the rest level for the force (the sensor's own zero unless the mapping stated
  a rest). A recording that never leaves contact is therefore tared like a lab would by hand.
- **Gate**: frames whose reference is under ``min_force_n`` (L1, as the network's training data
  dropped) are left out, and, where the recording has PDC, frames whose tared PDC is at the
  network's gate; a recording without PDC is gated on the reference alone.
- **Split**: the two sensors' frames differ by an unknown rotation, fitted (Kabsch) on one half
  and tested on the other: by contact (even / odd) when there are at least ``min_contacts``,
  otherwise in time (the first half of the frames, then the second), so one long press scores.
- **Sign**: both conventions of the reference are fitted; the better one on the fitting half is
  used when it wins by ``sign_margin_deg``, otherwise the stated one; a disagreement with the
  mapping's stated sign is said.
- **Checks**: a finger whose electrodes do not follow the force is not evaluated (was it
  pressed?), and a no-contact recording that disagrees with the finger's lowest-force frames by
  more than the drift is named (another finger's file?).

Beside the network: the simplest baseline, the fitting half's mean direction for every test
frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.logs.reader import FAST, LogError, decode_generic, scan_mcap

WRENCH, EVENTS = "/ft/wrench", "/press/events"
#: An unloaded BioTac sits 50-400 counts from a baseline taken earlier in the session
#: (docs/sources.md, BioTac 3): a no-contact level further off than this is not this finger's.
DRIFT_COUNTS = 400.0
#: A pressed BioTac's electrodes respond to the force: the sum over the 19 of |least-squares
#: slope of counts against |F|| is 1,100-2,000 counts per N on real fingers (docs/sources.md, BioTac
#: section 3); an unpressed finger's is its noise's (a few counts per N). A finger under a
#: tenth of the weakest real one is not evaluated.
MIN_SENSITIVITY = 100.0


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

    @property
    def absent(self) -> set[str]:
        """The BioTac fields the recording lacks (written as 0 by ingest)."""
        a = self.meta.get("absent_fields", "none")
        return set() if a in ("", "none") else {x.strip() for x in a.split(",")}

    @property
    def rest_level(self) -> tuple[np.ndarray, str]:
        """The force at rest: the sensor's own zero, or the rest the mapping stated."""
        lvl = self.meta.get("force_rest_level_n")
        if lvl:
            return np.asarray(json.loads(lvl), float), self.meta.get("force_level", "stated rest")
        return np.zeros(3), "sensor zero"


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
        if c["finger"] not in fingers:
            raise LogError(path, f"contact {cid} is assigned to finger {c['finger']!r}, which is "
                                 f"none of the recording's ({', '.join(fingers)})",
                           topic=EVENTS, trial=cid)
        tare = ((c["no_contact_start"], c["no_contact_end"]) if "no_contact_start" in c
                and "no_contact_end" in c else None)
        contacts.append({"id": cid, "finger": c["finger"], "start": c["contact_start"],
                         "end": c["contact_end"], "tare": tare})
    log = PressLog(path, fingers, frames, nc, w["time"], w["wrench"], contacts, meta)
    check_metadata(log)
    return log


def _stated_rate(log: PressLog, key: str, t: np.ndarray, topic: str) -> None:
    stated = log.meta.get(key)
    if stated in (None, "", "nan") or len(t) < 3:
        return
    rate = 1e9 / float(np.median(np.diff(t)))
    if abs(rate / float(stated) - 1.0) > 0.05:
        raise LogError(log.path, f"its stamps come at {rate:.1f} Hz (median spacing), but the "
                                 f"recording's metadata says {key} = {float(stated):g}: the "
                                 f"file contradicts itself (edited, or another file's "
                                 f"metadata?)", topic=topic)


def check_metadata(log: PressLog) -> None:
    """What a press recording's metadata states, held against its data: the BioTac and wrench
    rates against their stamps, the contact count against the events, and the fields said
    absent against the values (an absent field is written as 0)."""
    for f in log.fingers:
        _stated_rate(log, "biotac_rate_hz", log.frames[f]["time"], f"/biotac/{f}")
    _stated_rate(log, "wrench_rate_hz", log.wrench_t, WRENCH)
    stated = log.meta.get("contacts")
    if stated not in (None, "") and int(stated) != len(log.contacts):
        raise LogError(log.path, f"its metadata says {int(stated)} contacts, but its contact "
                                 f"events hold {len(log.contacts)}", topic=EVENTS)
    if "pdc" in log.absent:
        for f in log.fingers:
            if np.any(log.frames[f]["pdc"] != 0):
                raise LogError(log.path, "its metadata says the PDC is absent, but the frames "
                                         "hold PDC values", topic=f"/biotac/{f}")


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


def frame_reference(wt: np.ndarray, wf: np.ndarray, t: np.ndarray, frame_ns: int
                    ) -> tuple[np.ndarray, np.ndarray]:
    """The reference force averaged over each frame's (t - frame, t], and whether the frame
    has any sample."""
    csum = np.vstack([np.zeros((1, 3)), np.cumsum(wf, axis=0)])
    lo = np.searchsorted(wt, t - frame_ns, side="right")
    hi = np.searchsorted(wt, t, side="right")
    ok = hi > lo
    ref = np.where(ok[:, None], (csum[hi] - csum[lo]) / np.maximum(hi - lo, 1)[:, None], 0.0)
    return ref, ok


def no_contact_mismatch(electrodes: np.ndarray, force: np.ndarray, no_contact: np.ndarray,
                        level: np.ndarray) -> dict:
    """How a no-contact recording's 19 levels compare with the finger's frames at the
    recording's lowest force (the lowest 5 %, at least 10): the median |difference| (counts)
    and the correlation of the two patterns across the electrodes (each sensor's baselines
    differ per electrode by hundreds of counts; a drift or a light touch keeps the pattern),
    and whether they disagree (``mismatch``): the pattern lost (correlation under 0.5, with
    levels more than a quarter of the drift apart) or levels more than twice the drift apart."""
    mag = np.abs(force - level).sum(axis=1)
    k = min(len(mag), max(10, len(mag) // 20))
    low = np.median(electrodes[np.argsort(mag, kind="stable")[:k]], axis=0)
    nc = np.median(no_contact, axis=0)
    med = float(np.median(np.abs(low - nc)))
    corr = float(np.corrcoef(low, nc)[0, 1]) if np.std(low) > 0 and np.std(nc) > 0 else 1.0
    bad = (corr < 0.5 and med > DRIFT_COUNTS / 4) or med > 2 * DRIFT_COUNTS
    return {"median_abs_counts": med, "pattern_correlation": corr, "mismatch": bool(bad)}


def mismatch_text(d: dict) -> str:
    return (f"differ by {d['median_abs_counts']:.0f} counts (median over the 19) with a "
            f"pattern correlation of {d['pattern_correlation']:.2f} across the electrodes; a "
            f"BioTac drifts 50-400 counts within a session but keeps its pattern")


def response(tared: np.ndarray, reference: np.ndarray, contact: np.ndarray | None = None
             ) -> float:
    """How well a finger's electrodes follow the force: Spearman's rank correlation between
    |F| and the sum of |tared electrode| within each contact (one press rises and falls with
    its force; the scale differs between presses), the median over the contacts with at least
    10 frames (nan without one)."""
    from scipy.stats import spearmanr

    contact = np.zeros(len(tared), np.int64) if contact is None else contact
    rs = []
    for c in np.unique(contact):
        k = contact == c
        if k.sum() >= 10:
            r = spearmanr(np.linalg.norm(reference[k], axis=1),
                          np.abs(tared[k]).sum(axis=1)).statistic
            rs.append(float(r) if np.isfinite(r) else 0.0)
    return float(np.median(rs)) if rs else float("nan")


def sensitivity(electrodes: np.ndarray, reference: np.ndarray) -> float:
    """Sum over the electrodes of |least-squares slope of counts against |F||, counts per N
    (nan with fewer than 10 frames or a constant force)."""
    mag = np.linalg.norm(reference, axis=1)
    if len(mag) < 10 or np.ptp(mag) <= 0:
        return float("nan")
    x = mag - mag.mean()
    slopes = (x @ (electrodes - electrodes.mean(axis=0))) / (x @ x)
    return float(np.abs(slopes).sum())


@dataclass
class Frames:
    """A finger's usable frames, their tares and what was decided."""

    electrodes: np.ndarray              # (n, 19) tared
    pdc: np.ndarray | None              # (n,) tared, or None without PDC
    reference: np.ndarray               # (n, 3) tared
    contact: np.ndarray                 # (n,) contact id
    tares: list[dict]                   # per contact: id, tare, frames
    gate: str
    notes: list[str]


def contact_frames(log: PressLog, finger: str, min_force_n: float, pdc_gate: float,
                   drift_counts: float = DRIFT_COUNTS, frame_s: float = 0.01) -> Frames:
    """Tared electrodes, tared PDC and the tared reference of every usable frame of the
    finger's contacts (module docstring: tare and gate), with the tare each contact used."""
    fr = log.frames[finger]
    t, el = fr["time"], fr["electrodes"].astype(float)
    has_pdc = "pdc" not in log.absent
    pdc = fr["pdc"].astype(float) if has_pdc else None
    wt, wf = log.wrench_t, log.wrench[:, :3]
    level, level_name = log.rest_level
    frame_ns = int(frame_s * 1e9)
    nc = log.no_contact.get(finger)
    nc_el = np.median(nc["electrodes"].astype(float), axis=0) if nc is not None else None
    nc_pdc = (float(np.median(nc["pdc"])) if nc is not None and has_pdc else None)
    out: dict[str, list] = {k: [] for k in ("electrodes", "pdc", "reference", "contact")}
    tares, notes = [], []
    for c in log.contacts:
        if c["finger"] != finger:
            continue
        e0 = p0 = f0 = None
        why = ""
        if c["tare"] is not None:
            a, b = np.searchsorted(t, c["tare"])
            wa, wb = np.searchsorted(wt, c["tare"])
            if b - a < 1 or wb - wa < 1:
                why = "its no-contact window holds no frame or no force sample"
            else:
                fw = np.median(wf[wa:wb], axis=0)
                ew = np.median(el[a:b], axis=0)
                off = float(np.abs(fw - level).sum())
                drift = (float(np.median(np.abs(ew - nc_el))) if nc_el is not None else 0.0)
                if off >= min_force_n:
                    why = (f"its no-contact window reads {off:.2f} N (L1) from the {level_name}: "
                           f"not at rest")
                elif drift > drift_counts:
                    why = (f"its no-contact window's electrodes are {drift:.0f} counts (median) "
                           f"from the no-contact recording: not at rest")
                else:
                    e0, f0, kind = ew, fw, "no-contact window"
                    p0 = float(np.median(pdc[a:b])) if has_pdc else None
        if e0 is None:
            if nc_el is None:
                notes.append(f"contact {c['id']}: left out: "
                             f"{why or 'no no-contact window before it'}, and no no-contact "
                             f"recording for {finger}")
                tares.append({"contact": c["id"], "tare": "none (left out)", "frames": 0})
                continue
            e0, p0, f0 = nc_el, nc_pdc, level
            kind = f"no-contact recording + {level_name}"
            if why:
                notes.append(f"contact {c['id']}: {why}; tared from the no-contact recording")
        i0, i1 = np.searchsorted(t, c["start"]), np.searchsorted(t, c["end"], side="right")
        ref, ok = frame_reference(wt, wf, t[i0:i1], frame_ns)
        ref = ref - f0
        use = ok & (np.abs(ref).sum(axis=1) >= min_force_n)
        if has_pdc:
            pt = pdc[i0:i1] - p0
            use &= pt > pdc_gate
            out["pdc"].append(pt[use])
        out["electrodes"].append(el[i0:i1][use] - e0)
        out["reference"].append(ref[use])
        out["contact"].append(np.full(int(use.sum()), c["id"]))
        tares.append({"contact": c["id"], "tare": kind, "frames": int(use.sum())})
    gate = (f"reference |F|_1 >= {min_force_n:g} N and tared PDC > {pdc_gate:g}" if has_pdc
            else f"reference |F|_1 >= {min_force_n:g} N (the recording has no PDC)")

    def cat(k: str, shape: tuple) -> np.ndarray:
        return np.concatenate(out[k]) if out[k] else np.zeros(shape)

    return Frames(cat("electrodes", (0, 19)), cat("pdc", (0,)) if has_pdc else None,
                  cat("reference", (0, 3)), cat("contact", (0,)).astype(np.int64), tares, gate,
                  notes)


def split_halves(contact: np.ndarray, min_contacts: int) -> tuple[np.ndarray, str]:
    """The fitting half (a mask over the frames, which are in time order): every other contact
    when there are at least ``min_contacts``, else the first half of the frames in time."""
    ids = np.unique(contact)
    if len(ids) >= min_contacts:
        return np.isin(contact, ids[::2]), "by contact (even-numbered fit, odd-numbered test)"
    fit = np.arange(len(contact)) < len(contact) // 2
    return fit, (f"in time (the first half of the frames fit, the second test: "
                 f"{len(ids)} contact{'s' if len(ids) != 1 else ''}, fewer than {min_contacts})")


def evaluate(force: np.ndarray, reference: np.ndarray, contact: np.ndarray, *,  # noqa: C901
             min_contacts: int = 4, sign_margin_deg: float = 5.0,
             sign_stated: str = "applied", tip: np.ndarray | None = None) -> dict:
    """Both sign conventions fitted on the fitting half (``split_halves``) and tested on the
    other; the convention used is the better fit by ``sign_margin_deg``, else the stated one
    ("as_recorded": the reference as the mapping's sign made it); the network beside the fitting
    half's mean direction. With ``tip`` (a mask: the frames whose contact is on the tip), the
    test frames' errors on the pad and on the tip too."""
    fit, split = split_halves(contact, min_contacts)
    test = ~fit
    out = {"split": split, "contacts_fit": int(len(np.unique(contact[fit]))),
           "contacts_test": int(len(np.unique(contact[test]))),
           "frames_fit": int(fit.sum()), "frames_test": int(test.sum())}
    if fit.sum() < 3 or test.sum() < 1:
        out["note"] = (f"too few usable frames to fit on one half and test on the other "
                       f"({int(fit.sum())} fit, {int(test.sum())} test)")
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
        if tip is not None:
            conv[name]["by_site"] = {
                site: {"frames": int(k.sum()),
                       "median_deg": float(np.median(err[k])) if k.any() else None,
                       "baseline_mean_direction_median_deg":
                           float(np.median(base[k])) if k.any() else None,
                       "magnitude_ratio_median": float(np.median(ratio[k])) if k.any() else None}
                for site, k in (("pad", ~tip[test]), ("tip", tip[test]))}
    out["conventions"] = conv
    better = min(conv, key=lambda k: conv[k]["fit_median_deg"])
    other = "flipped" if better == "as_recorded" else "as_recorded"
    margin = conv[other]["fit_median_deg"] - conv[better]["fit_median_deg"]
    out["better_fit"] = better
    out["sign_margin_deg"] = float(margin)
    stated_flip = {"applied": "reaction", "reaction": "applied"}.get(sign_stated, sign_stated)
    if margin >= sign_margin_deg:
        out["used"] = better
    else:
        out["used"] = "as_recorded"
        out.setdefault("notes", []).append(
            f"the two sign conventions fit within {margin:.1f} deg of each other on the "
            f"fitting half (less than {sign_margin_deg:g}): the stated sign ({sign_stated}) "
            f"is used")
    out["sign_used"] = sign_stated if out["used"] == "as_recorded" else stated_flip
    if out["used"] == "flipped":
        out.setdefault("notes", []).append(
            f"the mapping states wrench.sign = {sign_stated!r}, but the reverse "
            f"({stated_flip}) fits the network {margin:.1f} deg better on the fitting half: "
            f"the results use {stated_flip!r}; check the driver's convention")
    for k in ("median_deg", "p90_deg", "baseline_mean_direction_median_deg",
              "magnitude_ratio_median", "by_site"):
        if k in conv[out["used"]]:
            out[k] = conv[out["used"]][k]
    return out


def evaluate_finger(log: PressLog, finger: str, estimate, *, min_force_n: float,
                    pdc_gate: float, min_contacts: int, sign_margin_deg: float,
                    min_sensitivity: float = MIN_SENSITIVITY, drift_counts: float = DRIFT_COUNTS,
                    frames: Frames | None = None, tip: np.ndarray | None = None) -> dict:
    """One finger of a press recording, every decision said: its tares, gate, split, sign,
    the checks (responds to the force; no-contact recording plausible) and the errors.
    ``estimate(tared_electrodes, tared_pdc_or_None) -> (n, 3)`` is the network; ``frames``
    and ``tip``: the finger's :func:`contact_frames` and :func:`on_tip`, when the caller has
    them already (the press stage computes them once for this and :func:`sensor_figures`)."""
    fr = frames if frames is not None else contact_frames(log, finger, min_force_n, pdc_gate,
                                                          drift_counts)
    res: dict = {"gate": fr.gate, "tares": fr.tares, "frames": len(fr.reference),
                 "contacts": sum(c["finger"] == finger for c in log.contacts)}
    notes, warnings = list(fr.notes), []
    nc = log.no_contact.get(finger)
    if nc is not None:
        level, _ = log.rest_level
        ft = frame_reference(log.wrench_t, log.wrench[:, :3], log.frames[finger]["time"],
                             10_000_000)[0]
        d = no_contact_mismatch(log.frames[finger]["electrodes"].astype(float), ft,
                                nc["electrodes"].astype(float), level)
        res["no_contact_check"] = d
        if d["mismatch"]:
            warnings.append(f"{finger}: its no-contact recording and its lowest-force frames "
                            f"{mismatch_text(d)}: is it this finger's no-contact recording?")
    sens = sensitivity(fr.electrodes, fr.reference)
    rho = response(fr.electrodes, fr.reference, fr.contact)
    # reported beside it: within a press the total change should rise and fall with |F|
    res["sensitivity_counts_per_n"], res["response_rank_correlation"] = sens, rho
    if np.isfinite(sens) and sens < min_sensitivity:
        res["note"] = (f"not evaluated: its electrodes do not respond to the force (the sum of "
                       f"|slope| of counts against |F| is {sens:.0f} counts per N over "
                       f"{len(fr.reference)} frames; a pressed BioTac's is 1,100-2,000): was "
                       f"{finger} pressed, and is its file the right one?")
        warnings.append(f"{finger}: {res['note']}")
        res.update(notes=notes, warnings=warnings)
        return res
    force = estimate(fr.electrodes, fr.pdc).astype(float)
    res.update(evaluate(force, fr.reference, fr.contact, min_contacts=min_contacts,
                        sign_margin_deg=sign_margin_deg,
                        sign_stated=log.meta.get("ft_sign", "applied"),
                        tip=on_tip(fr.electrodes) if tip is None else tip))
    res["notes"] = notes + res.pop("notes", [])
    res["warnings"] = warnings
    return res


def on_tip(tared: np.ndarray) -> np.ndarray:
    """The frames whose contact lies on the tip (x > 0) by Lin's contact point (docs/sources.md,
    BioTac 4); the others are on the pad (the cylinder)."""
    from stages.tactile.force_net import contact_point

    return contact_point(tared)[:, 0] > 0 if len(tared) else np.zeros(0, bool)


def sensor_figures(log: PressLog, finger: str, *, min_force_n: float, pdc_gate: float,
                   frames: Frames | None = None, tip: np.ndarray | None = None) -> dict:
    """The finger's figures of docs/sources.md, BioTac 3 (stages/tactile/sensor_stats.py) on
    its usable contact frames (tared and gated as the network's are), with the share of those
    frames on the tip; a figure the recording cannot give is None. ``frames``, ``tip``: as
    for :func:`evaluate_finger`."""
    from stages.tactile.sensor_stats import finger_statistics

    fr = frames if frames is not None else contact_frames(log, finger, min_force_n, pdc_gate)
    nc = log.no_contact.get(finger)
    stats = finger_statistics(log.frames[finger]["electrodes"],
                              None if nc is None else nc["electrodes"], fr.electrodes,
                              fr.reference, fr.contact)
    out = {k: (float(v) if np.isfinite(v) else None) for k, v in stats.items()}
    tip = on_tip(fr.electrodes) if tip is None else tip
    out["frames"] = len(tip)
    out["tip_fraction"] = float(tip.mean()) if len(tip) else None
    return out
