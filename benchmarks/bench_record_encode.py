"""The tactile recording's encoding, per trial (issue 34: the recordings are a fifth of the
rebuild's work, and a trial's thousands of messages were a Python call each).

One paper-profile ch3 trial is simulated on the testbed (the recording stage's Testbed and
protocol, at the paper's physics and log rates); its log is then encoded, in turn in one process, by

- ``per_message``: the encoding the stage used before 2026-12-24 (one cdr.biotac /
  wrench_stamped / joint_state call per message, then a sort of the tuples) - the baseline;
- ``columnar``: the stage's encoding now (stages/tactile/sim/record.py: encode_trial, the
  cdr.*_many encoders and one lexsort),

and both must give the same messages, byte for byte; then written into an MCAP in memory, by

- ``mcap_write``: RawLogWriter.write a message at a time (mcap's Writer.add_message each: the
  stage's process before 2026-12-24) - the baseline;
- ``mcap_write_many``: RawLogWriter.write_many (the stage now),

which must give the same file, byte for byte. For scale: the simulation of that trial. Reported:
medians over rounds, milliseconds per trial, each ratio within a round (median), the trial's
whole cost before and now (simulation + encoding + writing) and its ratio, and the CPU.
Usage: python benchmarks/bench_record_encode.py [--rounds N]
"""

from __future__ import annotations

import argparse
import io
import statistics
import time

from common import REPO, write_result


def per_message(log, spec, t0: int) -> list[tuple[str, int, bytes]]:
    """The baseline: record_trial's encoding as it was (a call per message, a tuple sort)."""
    from stages.logs import cdr
    from stages.robot.wam import JOINT_NAMES
    from stages.tactile.sim.record import FT_FRAME, SENSOR_FRAMES

    def ns(t: float) -> int:
        return t0 + int(round(t * 1e9))

    msgs = []
    for k, t in enumerate(log.biotac_t):
        stamp = ns(t)
        for i, frame in enumerate(SENSOR_FRAMES):
            msgs.append((stamp, i, f"/biotac/{frame}", cdr.biotac(
                stamp, frame, int(log.pdc[i, k]), int(log.tdc[i, k]), int(log.tac[i, k]),
                log.pac[i, k].tolist(), log.electrodes[i, k].tolist())))
    for t, w in zip(log.wrench_t, log.wrench, strict=True):
        stamp = ns(t)
        msgs.append((stamp, 2, "/object/wrench", cdr.wrench_stamped(stamp, FT_FRAME, w.tolist())))
    names = [*JOINT_NAMES, "finger_left_slide", "finger_right_slide"]
    for t, q, qd, tau in zip(log.joint_t, log.joint_q, log.joint_qd, log.joint_tau, strict=True):
        stamp = ns(t)
        msgs.append((stamp, 3, "/wam/joint_states", cdr.joint_state(
            stamp, "wam_base", names, q.tolist(), qd.tolist(), tau.tolist())))
    for name, t in log.events:
        stamp = ns(t)
        msgs.append((stamp, 4, "/trial/events", cdr.trial_event(
            stamp, FT_FRAME, name, spec.trial_id, spec.session, spec.replicate, spec.angle,
            spec.speed, spec.distance, spec.grip_level, spec.grip_force)))
    msgs.sort(key=lambda m: (m[0], m[1]))
    return [(m[2], m[0], m[3]) for m in msgs]


def paper_trial():
    """The first trial of the paper ch3 protocol's first session at the paper's physics and
    log rates (the skin at the testbed's defaults: the encoding sees only the rates)."""
    import numpy as np

    from pipeline.params import load_params
    from stages.tactile.sim.biotac import SensorInstance
    from stages.tactile.sim.protocol import Protocol
    from stages.tactile.sim.testbed import Testbed, TestbedConfig

    params = load_params(REPO / "params.toml", "paper").values

    def table(name: str) -> dict:
        return {k[len(name) + 1:]: v for k, v in params.items() if k.startswith(name + ".")}

    protocol = Protocol.from_params("ch3", table("tactile.protocol.ch3"))
    sim = table("tactile.sim")
    rec = table("tactile.record")
    tb = Testbed(TestbedConfig(contact_angle_deg=protocol.contact_angle_deg,
                               physics_hz=int(sim["physics_hz"]), wrench_hz=int(rec["wrench_hz"]),
                               joint_hz=int(rec["joint_hz"])))
    rng = np.random.default_rng(0)
    sensors = (SensorInstance.draw(rng), SensorInstance.draw(rng))
    spec = protocol.session_trials(0, rng)[0]
    return tb, spec, sensors


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args()
    import numpy as np

    from stages.logs.mcap_io import RawLogWriter
    from stages.tactile.sim.record import TOPICS, encode_trial

    tb, spec, sensors = paper_trial()
    t = time.perf_counter()
    log = tb.run_trial(spec, sensors, np.zeros(6))
    simulate = time.perf_counter() - t
    t0 = 1_700_000_000_000_000_000
    ref = per_message(log, spec, t0)
    same = encode_trial(log, spec, t0) == ref
    times: dict[str, list[float]] = {k: [] for k in ("per_message", "columnar", "mcap_write",
                                                      "mcap_write_many")}
    ratios: dict[str, list[float]] = {"encode": [], "write": []}
    files = set()
    for _ in range(args.rounds):
        t = time.perf_counter()
        per_message(log, spec, t0)
        times["per_message"].append(time.perf_counter() - t)
        t = time.perf_counter()
        encode_trial(log, spec, t0)
        times["columnar"].append(time.perf_counter() - t)
        ratios["encode"].append(times["per_message"][-1] / times["columnar"][-1])
        for how in ("mcap_write", "mcap_write_many"):
            buf = io.BytesIO()
            t = time.perf_counter()
            w = RawLogWriter(buf, TOPICS)
            if how == "mcap_write":
                for topic, stamp, data in ref:
                    w.write(topic, stamp, data)
            else:
                w.write_many(ref)
            w.finish()
            times[how].append(time.perf_counter() - t)
            files.add(buf.getvalue())
        ratios["write"].append(times["mcap_write"][-1] / times["mcap_write_many"][-1])
    ms = {k: round(1e3 * statistics.median(v), 2) for k, v in times.items()}
    sim = 1e3 * simulate
    before = sim + ms["per_message"] + ms["mcap_write"]
    now = sim + ms["columnar"] + ms["mcap_write_many"]
    write_result("record_encode", {
        "benchmark": "record_encode", "messages_per_trial": len(ref), "rounds": args.rounds,
        "byte_identical": {"messages": same, "file": len(files) == 1},
        "simulate_ms": round(sim, 1), "median_ms": ms,
        "columnar_over_per_message": round(statistics.median(ratios["encode"]), 3),
        "write_many_over_write": round(statistics.median(ratios["write"]), 3),
        "trial_ms": {"before": round(before, 1), "now": round(now, 1)},
        "trial_before_over_now": round(before / now, 3),
        "encode_and_write_share": {"before": round((before - sim) / before, 3),
                                   "now": round((now - sim) / now, 3)}})
    if not same or len(files) != 1:
        raise SystemExit("the stage's encoding or writing differs from the per-message one")


if __name__ == "__main__":
    main()
