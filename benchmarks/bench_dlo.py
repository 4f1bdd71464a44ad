"""DLO testbed speed: one 30 s post-wrapping run per DLO (FT), on one core.

Target (issue 8): each 30 s run simulates in under 30 s of wall time (real-time factor > 1).
Baseline measured in the same run: the same scene stepped with the arm held and no controller
(the physics alone), so the controller + motion-control overhead shows as a ratio.
"""

from __future__ import annotations

import math
import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from common import write_result  # noqa: E402


def main() -> None:
    import numpy as np

    from stages.dlo.sim.tasks import PostGeometry, post_testbed, run_post
    from stages.dlo.sim.testbed import DLO, RobotConfig, Scene

    dlos = {"rope": DLO("rope", 0.032, 0.7, 150.2e6, 0.5, 30, 0.016, 0.0, False),
            "fishing_line": DLO("fishing_line", 0.00033, 0.00008, 2.7e9, 0.25, 40, 0.0015,
                                0.005, True)}
    geo = PostGeometry(12.5, math.radians(8.0), 0.04, 0.295)
    doc = {"duration_s": 30.0, "physics_hz": 2000, "control_hz": 500}
    for name, dlo in dlos.items():
        tb = post_testbed(dlo, geo, RobotConfig(), Scene(), 0)
        t = time.perf_counter()
        for _ in range(2500):                      # 5 s of the physics alone
            tb.step(np.zeros(3))
        physics_only = (time.perf_counter() - t) / 5.0
        tb.close()
        log = run_post(dlo, "FT", 0.02, 0.0, geo, 30.0, RobotConfig(), Scene(), 0)
        wall = log.info["wall_s"]
        doc[name] = {"wall_s": wall, "real_time_factor": 30.0 / wall,
                     "wall_per_sim_s_physics_and_arm_only": physics_only,
                     "controller_overhead_ratio": (wall / 30.0) / physics_only,
                     "target_met": wall < 30.0}
    write_result("bench_dlo", doc)


if __name__ == "__main__":
    main()
