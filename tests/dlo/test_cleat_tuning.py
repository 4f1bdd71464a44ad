"""The cleat is tuned on the post's rope (stages/dlo/sim/record.py): it takes the gains the
post's FT rope run logged and the probes behind them, probes the testbed only where the post has
no such run, and names a post record it cannot use."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from pipeline import MFMError
from stages.dlo.sim import record as R

PROBES = [{"k": 0.002, "verdict": "decays", "p2p_last": 0.0196, "p2p_prev": 0.0202,
           "period_s": 0.0079},
          {"k": 0.0311, "verdict": "sustained", "at_s": 13.106, "period_s": 0.06662068965517241}]
RUN = {"controller": "FT", "dlo": "rope", "kp": repr(0.018667585107308322),
       "kd": repr(0.0001736085414979674), "k_u": repr(0.0233344813841354),
       "t_u": repr(0.07440000000000001), "zn_kp": repr(0.018667585107308322),
       "zn_kd": repr(0.0001736085414979674), "tuning_probes": json.dumps(PROBES)}


def _post(folder: Path, run: dict | None = None, name: str = "ft-rope.mcap") -> Path:
    from stages.logs.mcap_io import RawLogWriter

    folder.mkdir(parents=True, exist_ok=True)
    path = folder / name
    with open(path, "wb") as f:
        w = RawLogWriter(f, R.TOPICS)
        w.metadata("run", RUN if run is None else run)
        w.finish()
    return path


def test_the_post_ft_rope_record_gives_the_gains_and_the_probes_as_logged(tmp_path):
    t = R.post_rope_tuning(_post(tmp_path / "post").parent)
    assert t["kp"] == 0.018667585107308322 and t["kd"] == 0.0001736085414979674   # exact
    assert t["zn"] == {"k_u": 0.0233344813841354, "t_u": 0.07440000000000001,
                       "zn_kp": 0.018667585107308322, "zn_kd": 0.0001736085414979674,
                       "probes": PROBES}
    # what the cleat's record then says of its tuning: the post's probes, byte for byte
    assert json.dumps(t["zn"]["probes"]) == RUN["tuning_probes"]


def test_no_ft_rope_run_or_no_gains_in_it_means_the_testbed_tunes(tmp_path):
    assert R.post_rope_tuning(tmp_path / "nothing") is None
    _post(tmp_path / "fishing", name="ft-fishing_line.mcap")
    assert R.post_rope_tuning(tmp_path / "fishing") is None          # the rope not on the post
    lab = {k: v for k, v in RUN.items() if k not in ("kp", "kd")}
    assert R.post_rope_tuning(_post(tmp_path / "lab", lab).parent) is None
    # a lab's record with gains only: those gains, no Ziegler-Nichols results
    only = {"controller": "FT", "dlo": "rope", "kp": "0.02", "kd": "0"}
    t = R.post_rope_tuning(_post(tmp_path / "only", only).parent)
    assert (t["kp"], t["kd"], t["zn"]) == (0.02, 0.0, {"probes": []})


@pytest.mark.parametrize("key, value, said", [
    ("kp", "fast", "kp = 'fast': expected a finite number >= 0"),
    ("kd", "-0.001", "kd = '-0.001': expected a finite number >= 0"),
    ("kp", "nan", "kp = 'nan'"),
    ("t_u", "inf", "t_u = 'inf'"),
    ("tuning_probes", "[{", "tuning_probes is not JSON"),
])
def test_a_post_record_that_lies_about_its_gains_is_named(tmp_path, key, value, said):
    path = _post(tmp_path / "post", {**RUN, key: value})
    with pytest.raises(MFMError) as e:
        R.post_rope_tuning(path.parent)
    assert str(path) in str(e.value) and said in str(e.value)


def test_a_damaged_post_run_is_named_not_read(tmp_path):
    path = _post(tmp_path / "post")
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 40])                         # the footer cut off
    with pytest.raises(MFMError, match="tuned on the post's FT rope run, but .*ft-rope.mcap"):
        R.post_rope_tuning(path.parent)


def test_the_cleat_takes_the_post_gains_and_probes_only_without_them(monkeypatch):
    """With the post's tuning no probe runs and the FT gains are the post's; without it the
    testbed's probes give k_P = kp_factor 0.8 K_u, k_D = kd_factor 0.8 K_u T_u / 8."""
    calls = []

    def probe(dlo, robot, post, tune, seed):
        calls.append(seed)
        return {"k_u": 0.03, "t_u": 0.08, "zn_kp": 0.024, "zn_kd": 0.00024, "probes": []}, 12.0

    monkeypatch.setattr(R, "tuned_gains", probe)
    tuning = {"kp_factor": 0.5, "kd_factor": 2.0}
    post = {"kp": 0.018, "kd": 0.00017, "zn": {"k_u": 0.0225, "probes": PROBES}}
    zn, t, kp, kd = R.cleat_ft_tuning({"post_tuning": post, "tuning": tuning}, None, None)
    assert (zn, t, kp, kd) == (post["zn"], 0.0, 0.018, 0.00017) and calls == []
    zn, t, kp, kd = R.cleat_ft_tuning({"post_tuning": None, "tuning": tuning, "post": {},
                                       "tune_seed": 7}, None, None)
    assert calls == [7] and t == 12.0 and zn["k_u"] == 0.03
    assert kp == pytest.approx(0.012) and kd == pytest.approx(0.00048)


def test_the_smoke_cleat_is_tuned_on_the_smoke_post_rope(smoke):
    """In the pipeline: the cleat's record states the post's FT rope tuning (its probes, K_u,
    T_u) and gains that are the post's FT gains over the cleat's x*, bit for bit."""
    from stages.logs.reader import scan_mcap

    raw = smoke.root / "data_raw" / "dlo"
    post = scan_mcap(raw / "post" / "ft-rope.mcap", set()).metadata["run"]
    cleat = scan_mcap(raw / "cleat" / "fvt-rope.mcap", set()).metadata["run"]
    assert cleat["tuned_on"] == "post ft-rope.mcap"
    assert cleat["tuning_probes"] == post["tuning_probes"]
    assert all(cleat[k] == post[k] for k in ("k_u", "t_u", "zn_kp", "zn_kd"))
    speed = float(cleat["speed_m_s"])
    assert float(cleat["kp"]) == float(post["kp"]) * (1.0 / speed)
    assert float(cleat["kd"]) == float(post["kd"]) * (1.0 / speed)
    assert math.isfinite(float(cleat["kp"])) and float(cleat["kp"]) > 0
