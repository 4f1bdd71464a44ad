"""Parameter sweeps on the engine: ``mfm sweep SPEC.toml`` (docs/sweeps.md).

A sweep is a set of variants, each an ordinary pipeline run of one target with ``--set``
overrides. Every variant runs in its own view of the workspace (artifacts/sweeps/<name>/runs/
<id>/: its own lock, links and logs) that shares the workspace's run-cache, so a stage whose
inputs, code and params do not involve the swept keys is computed once and restored
everywhere else. The first variant runs alone (it computes the shared upstream); the others run
in parallel on local processes or a Dask cluster.

Results accumulate in artifacts/sweeps/<name>/results.parquet (one row per finished variant,
written after each one) and results.md; a killed sweep restarts where it stopped: finished
variants are read back, unfinished ones restore whatever stages they had completed.

Spec (TOML)::

    name = "cnn-lr-wd"
    target = "tactile.evaluate@ch3"
    profile = "smoke"                       # optional
    strategy = "grid"                       # grid | random | halving
    samples = 8                             # random and halving: how many variants
    seed = 0                                # random and halving
    parallel = 2                            # variants at once
    objective = { stage = "tactile.evaluate@ch3", metric = "median_error_deg", goal = "min" }
    set = { "tactile.cnn.epochs" = 2 }      # fixed overrides for every variant
    [space]
    "tactile.cnn.lr" = { log_range = [1e-5, 1e-3], points = 3 }   # grid points / random draw
    "tactile.cnn.batch_size" = { choices = [128, 256] }
    "tactile.cnn.weight_decay" = { range = [0.0, 1e-2], points = 2 }
    [halving]                               # strategy = "halving"
    budget = "tactile.cnn.epochs"; min = 1; max = 8; eta = 2
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any

from .errors import MFMError

STRATEGIES = ("grid", "random", "halving")


# -- the spec -------------------------------------------------------------------------------------


class Dimension:
    __slots__ = ("key", "kind", "values", "lo", "hi", "points", "integer")

    def __init__(self, key: str, spec: Any, where: str):
        self.key = key
        if not isinstance(spec, dict):
            spec = {"choices": spec if isinstance(spec, list) else [spec]}
        kinds = [k for k in ("choices", "range", "log_range") if k in spec]
        if len(kinds) != 1:
            raise MFMError(f"{where}: space key {key!r} needs exactly one of choices, range, "
                           f"log_range (got {sorted(spec)})")
        self.kind = kinds[0]
        self.points = int(spec.get("points", 3))
        self.values: list[Any] = []
        self.lo = self.hi = 0.0
        self.integer = bool(spec.get("integer", False))
        if self.kind == "choices":
            self.values = list(spec["choices"])
            if not self.values:
                raise MFMError(f"{where}: space key {key!r} has no choices")
        else:
            lo, hi = spec[self.kind]
            self.lo, self.hi = float(lo), float(hi)
            if self.kind == "log_range" and (self.lo <= 0 or self.hi <= 0):
                raise MFMError(f"{where}: log_range of {key!r} must be positive")
            if self.hi < self.lo:
                raise MFMError(f"{where}: range of {key!r} is empty ({lo} > {hi})")

    def _cast(self, x: float) -> Any:
        return int(round(x)) if self.integer else float(x)

    def grid(self) -> list[Any]:
        if self.kind == "choices":
            return list(self.values)
        n = max(1, self.points)
        if n == 1:
            return [self._cast(self.lo)]
        if self.kind == "range":
            return [self._cast(self.lo + (self.hi - self.lo) * i / (n - 1)) for i in range(n)]
        a, b = math.log(self.lo), math.log(self.hi)
        return [self._cast(math.exp(a + (b - a) * i / (n - 1))) for i in range(n)]

    def draw(self, rng) -> Any:
        if self.kind == "choices":
            return self.values[int(rng.integers(len(self.values)))]
        if self.kind == "range":
            return self._cast(rng.uniform(self.lo, self.hi))
        return self._cast(math.exp(rng.uniform(math.log(self.lo), math.log(self.hi))))


class Spec:
    def __init__(self, data: dict[str, Any], path: Path):
        where = str(path)
        missing = [k for k in ("name", "target", "objective", "space") if k not in data]
        if missing:
            raise MFMError(f"{where}: missing {', '.join(missing)}")
        self.path = path
        self.name = str(data["name"])
        if not self.name.replace("-", "").replace("_", "").isalnum():
            raise MFMError(f"{where}: name {self.name!r} must be letters, digits, - and _")
        self.target = str(data["target"])
        self.profile = data.get("profile")
        self.strategy = data.get("strategy", "grid")
        if self.strategy not in STRATEGIES:
            raise MFMError(f"{where}: strategy {self.strategy!r}: expected one of "
                           f"{', '.join(STRATEGIES)}")
        self.samples = int(data.get("samples", 8))
        self.seed = int(data.get("seed", 0))
        self.parallel = max(1, int(data.get("parallel", 1)))
        obj = data["objective"]
        for k in ("stage", "metric"):
            if k not in obj:
                raise MFMError(f"{where}: objective needs {k!r}")
        self.objective_stage, self.metric = str(obj["stage"]), str(obj["metric"])
        self.goal = obj.get("goal", "min")
        if self.goal not in ("min", "max"):
            raise MFMError(f"{where}: objective goal {self.goal!r}: expected min or max")
        self.fixed = dict(data.get("set", {}))
        self.space = [Dimension(k, v, where) for k, v in data["space"].items()]
        if not self.space:
            raise MFMError(f"{where}: the space is empty")
        self.halving = data.get("halving", {})
        if self.strategy == "halving":
            for k in ("budget", "min", "max"):
                if k not in self.halving:
                    raise MFMError(f"{where}: [halving] needs {k!r}")
            if self.halving["budget"] in {d.key for d in self.space}:
                raise MFMError(f"{where}: the halving budget {self.halving['budget']!r} "
                               f"cannot also be swept")

    @classmethod
    def load(cls, path: Path) -> Spec:
        import tomllib

        try:
            with open(path, "rb") as f:
                return cls(tomllib.load(f), path)
        except FileNotFoundError:
            raise MFMError(f"sweep spec {path} not found") from None
        except tomllib.TOMLDecodeError as e:
            raise MFMError(f"sweep spec {path}: {e}") from None

    def points(self) -> list[dict[str, Any]]:
        """The variants' swept values (before any halving budget)."""
        if self.strategy == "grid":
            keys = [d.key for d in self.space]
            return [dict(zip(keys, combo, strict=True))
                    for combo in itertools.product(*(d.grid() for d in self.space))]
        import numpy as np

        rng = np.random.default_rng(self.seed)
        out: list[dict[str, Any]] = []
        seen: set[str] = set()
        tries = 0
        while len(out) < self.samples and tries < 100 * self.samples:
            tries += 1
            p = {d.key: d.draw(rng) for d in self.space}
            k = json.dumps(p, sort_keys=True)
            if k not in seen:
                seen.add(k)
                out.append(p)
        return out


def variant_id(overrides: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(overrides, sort_keys=True).encode()).hexdigest()[:12]


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return str(v)


# -- running one variant --------------------------------------------------------------------------


def run_variant(job: dict[str, Any]) -> dict[str, Any]:
    """Run one variant in its own view of the workspace; return its objective (a worker)."""
    from .runner import Engine
    from .states import Result
    from .workspace import Layout

    root = Path(job["root"])
    base = Layout.at(root)
    vdir = Path(job["dir"])
    vdir.mkdir(parents=True, exist_ok=True)
    link = vdir / "cache"
    base.cache.mkdir(parents=True, exist_ok=True)
    if not link.is_symlink():
        os.symlink(base.cache, link)
    layout = Layout(root=base.root, artifacts=vdir.resolve(), raw=base.raw)
    overrides = [f"{k}={_toml_value(v)}" for k, v in sorted(job["overrides"].items())]
    log = open(vdir / "sweep.log", "a")  # noqa: SIM115 - closed below

    def echo(msg: str) -> None:
        print(msg, file=log, flush=True)

    t0 = time.perf_counter()
    try:
        eng = Engine(layout, profile=job["profile"], overrides=overrides,
                     executor=job.get("executor"), workers=job.get("workers"), echo=echo)
        rep = eng.run([job["target"]], jobs=job.get("workers"))
        ran = sorted(o.name for o in rep.outcomes if o.result == Result.RAN)
        if not rep.ok:
            return {"id": job["id"], "status": "failed", "objective": None, "ran": ran,
                    "wall_s": time.perf_counter() - t0,
                    "error": f"failed: {', '.join(rep.failed)} (logs in {vdir}/logs)"}
        metrics = eng.lock["stages"].get(job["objective_stage"], {}).get("metrics", {})
        value: Any = metrics.get(job["metric"])          # a flat key (may contain dots) ...
        if value is None:                                # ... or a path into nested metrics
            value = metrics
            for part in job["metric"].split("."):
                value = value.get(part) if isinstance(value, dict) else None
        if not isinstance(value, int | float) or isinstance(value, bool):
            return {"id": job["id"], "status": "failed", "objective": None, "ran": ran,
                    "wall_s": time.perf_counter() - t0,
                    "error": f"metric {job['metric']!r} of {job['objective_stage']} is "
                             f"{value!r}, not a number (metrics: {sorted(metrics)})"}
        return {"id": job["id"], "status": "ok", "objective": float(value), "ran": ran,
                "wall_s": time.perf_counter() - t0, "error": ""}
    except MFMError as e:
        return {"id": job["id"], "status": "failed", "objective": None, "ran": [],
                "wall_s": time.perf_counter() - t0, "error": str(e)}
    finally:
        log.close()


def run_variant_in_subprocess(job: dict[str, Any]) -> dict[str, Any]:
    """``run_variant`` in a fresh interpreter: Dask's worker processes are daemonic and may
    not start the engine's per-stage child processes themselves."""
    import subprocess

    code_root = str(Path(__file__).resolve().parents[1])
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (code_root, job["root"],
                                                    env.get("PYTHONPATH", "")) if p)
    r = subprocess.run([sys.executable, "-c", "import json, sys; from pipeline.sweep import "
                        "run_variant; print(json.dumps(run_variant(json.load(sys.stdin))))"],
                       input=json.dumps(job), capture_output=True, text=True, cwd=job["root"],
                       env=env)
    lines = r.stdout.strip().splitlines()
    if r.returncode != 0 or not lines:
        return {"id": job["id"], "status": "failed", "objective": None, "ran": [],
                "wall_s": 0.0, "error": f"variant process exited {r.returncode}: "
                                        f"{r.stderr.strip()[-500:]}"}
    return json.loads(lines[-1])


# -- the sweep ------------------------------------------------------------------------------------


class Sweep:
    def __init__(self, spec: Spec, root: Path, executor: str | None = None,
                 parallel: int | None = None, echo=None):
        self.spec, self.root = spec, root
        self.executor = executor
        self.parallel = parallel or spec.parallel
        self.dir = root / "artifacts" / "sweeps" / spec.name
        self.results_path = self.dir / "results.parquet"
        self.echo = echo or (lambda m: print(m, file=sys.stderr, flush=True))
        self.rows: dict[str, dict[str, Any]] = self._read_rows()

    def _read_rows(self) -> dict[str, dict[str, Any]]:
        if not self.results_path.exists():
            return {}
        import pyarrow.parquet as pq

        t = pq.read_table(self.results_path).to_pylist()
        return {r["variant"]: r for r in t}

    def _write_rows(self) -> None:
        import pyarrow as pa
        import pyarrow.parquet as pq

        self.dir.mkdir(parents=True, exist_ok=True)
        rows = sorted(self.rows.values(), key=lambda r: (r["rung"], r["variant"]))
        keys: list[str] = []
        for r in rows:
            keys += [k for k in r if k not in keys]
        cols = {k: [r.get(k) for r in rows] for k in keys}
        tmp = self.results_path.with_suffix(".tmp")
        pq.write_table(pa.table(cols), tmp)
        os.replace(tmp, self.results_path)
        (self.dir / "results.md").write_text(self.markdown())

    def _job(self, point: dict[str, Any], rung: int, budget: Any) -> dict[str, Any]:
        overrides = {**self.spec.fixed, **point}
        if budget is not None:
            overrides[self.spec.halving["budget"]] = budget
        vid = variant_id(overrides)
        workers = max(1, (os.cpu_count() or 1) // self.parallel)
        return {"id": vid, "root": str(self.root), "dir": str(self.dir / "runs" / vid),
                "overrides": overrides, "point": point, "rung": rung, "budget": budget,
                "profile": self.spec.profile, "target": self.spec.target,
                "objective_stage": self.spec.objective_stage, "metric": self.spec.metric,
                "executor": None, "workers": workers}

    def _record(self, job: dict[str, Any], res: dict[str, Any]) -> None:
        row = {"variant": job["id"], "rung": job["rung"], "status": res["status"],
               "objective": res["objective"], "wall_s": res["wall_s"],
               "stages_ran": len(res["ran"]), "error": res["error"]}
        if job["budget"] is not None:
            row["budget"] = job["budget"]
        for k, v in job["point"].items():
            row[k] = json.dumps(v) if isinstance(v, list | dict) else v
        self.rows[job["id"]] = row
        self._write_rows()
        obj = "-" if res["objective"] is None else f"{res['objective']:.6g}"
        point = ", ".join(f"{k}={v}" for k, v in job["point"].items())
        budget = "" if job["budget"] is None else f", budget {job['budget']}"
        self.echo(f"sweep {self.spec.name}: {job['id']} {res['status']} objective {obj} "
                  f"({point}{budget}) in {res['wall_s']:.1f} s, {len(res['ran'])} stages ran")
        if res["status"] != "ok":
            self.echo(f"  {res['error']}")

    def _run_jobs(self, jobs: list[dict[str, Any]]) -> None:
        todo = [j for j in jobs if self.rows.get(j["id"], {}).get("status") != "ok"]
        done = len(jobs) - len(todo)
        if done:
            self.echo(f"sweep {self.spec.name}: {done} of {len(jobs)} variants already finished")
        if not todo:
            return
        # the first variant alone: it computes the upstream the others share
        first, rest = todo[0], todo[1:]
        self._record(first, run_variant(first))
        if not rest:
            return
        if self.executor and self.executor.startswith("dask://"):
            from distributed import Client, as_completed

            client = Client(self.executor[len("dask://"):])
            try:
                futs = {client.submit(run_variant_in_subprocess, j, pure=False): j
                        for j in rest}
                for fut in as_completed(futs):
                    self._record(futs[fut], fut.result())
            finally:
                client.close()
            return
        if self.parallel <= 1:
            for j in rest:
                self._record(j, run_variant(j))
            return
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(self.parallel, mp_context=mp.get_context("spawn")) as pool:
            futs = {pool.submit(run_variant, j): j for j in rest}
            for fut in as_completed(futs):
                self._record(futs[fut], fut.result())

    def run(self) -> dict[str, Any] | None:
        spec = self.spec
        points = spec.points()
        self.echo(f"sweep {spec.name}: {spec.strategy}, {len(points)} variants of "
                  f"{spec.target}, objective {spec.goal} {spec.objective_stage}:{spec.metric}")
        if spec.strategy != "halving":
            self._run_jobs([self._job(p, 0, None) for p in points])
        else:
            h = spec.halving
            eta = float(h.get("eta", 2))
            budget = h["min"]
            cands = points
            rung = 0
            while True:
                jobs = [self._job(p, rung, budget) for p in cands]
                self._run_jobs(jobs)
                scored = [(self.rows[j["id"]]["objective"], i) for i, j in enumerate(jobs)
                          if self.rows[j["id"]]["status"] == "ok"]
                if len(cands) <= 1 or budget >= h["max"] or not scored:
                    break
                scored.sort(reverse=spec.goal == "max")
                keep = max(1, math.ceil(len(cands) / eta))
                cands = [cands[i] for _, i in scored[:keep]]
                nxt = budget * eta
                budget = min(h["max"], int(round(nxt)) if isinstance(h["min"], int) else nxt)
                rung += 1
        best = self.best()
        if best:
            self.echo(f"sweep {spec.name}: best {best['variant']} objective "
                      f"{best['objective']:.6g}; results in {self.dir}/results.md")
        return best

    def best(self) -> dict[str, Any] | None:
        ok = [r for r in self.rows.values() if r["status"] == "ok"]
        if not ok:
            return None
        top_rung = max(r["rung"] for r in ok)
        ok = [r for r in ok if r["rung"] == top_rung]
        return (min if self.spec.goal == "min" else max)(ok, key=lambda r: r["objective"])

    def markdown(self) -> str:
        keys = [d.key for d in self.spec.space]
        has_budget = any("budget" in r for r in self.rows.values())
        cols = ["variant", *keys, *(["budget", "rung"] if has_budget else []), "objective",
                "status", "wall (s)"]
        rows = sorted(self.rows.values(), key=lambda r: (
            -r["rung"], r["status"] != "ok",
            (r["objective"] if self.spec.goal == "min" else -r["objective"])
            if r["objective"] is not None else 0.0))
        best = self.best()
        lines = [f"# Sweep {self.spec.name}", "",
                 f"{self.spec.strategy} over {', '.join(keys)}; target {self.spec.target}; "
                 f"objective: {self.spec.goal} {self.spec.objective_stage}:{self.spec.metric}"
                 f"{'; profile ' + self.spec.profile if self.spec.profile else ''}.", ""]
        if best:
            params = ", ".join(f"`{k} = {best.get(k)}`" for k in keys)
            lines += [f"**Best: {best['variant']}**, objective {best['objective']:.6g}: {params}",
                      ""]
        lines += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
        for r in rows:
            cells = [r["variant"], *(str(r.get(k)) for k in keys)]
            if has_budget:
                cells += [str(r.get("budget")), str(r["rung"])]
            cells += ["-" if r["objective"] is None else f"{r['objective']:.6g}", r["status"],
                      f"{r['wall_s']:.1f}"]
            lines.append("| " + " | ".join(cells) + " |")
        return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    """``mfm sweep SPEC.toml [--executor dask://HOST:PORT] [--parallel N]`` or
    ``mfm sweep --show NAME``."""
    import argparse

    from .workspace import find_root

    ap = argparse.ArgumentParser(prog="mfm sweep", description=main.__doc__)
    ap.add_argument("spec", nargs="?", help="a sweep spec (TOML)")
    ap.add_argument("--show", metavar="NAME", help="print a sweep's results table")
    ap.add_argument("--executor", default=None, help="dask://HOST:PORT to run variants there")
    ap.add_argument("--parallel", type=int, default=None, help="variants at once (local)")
    ap.add_argument("-C", "--workspace", type=Path, default=None)
    args = ap.parse_args(argv)
    try:
        root = find_root(args.workspace)
        if args.show:
            md = root / "artifacts" / "sweeps" / args.show / "results.md"
            if not md.exists():
                raise MFMError(f"no sweep named {args.show!r} (no {md})")
            print(md.read_text(), end="")
            return 0
        if not args.spec:
            ap.error("give a SPEC.toml or --show NAME")
        spec = Spec.load(Path(args.spec))
        best = Sweep(spec, root, executor=args.executor, parallel=args.parallel).run()
        return 0 if best else 1
    except MFMError as e:
        print(f"mfm sweep: {e}", file=sys.stderr)
        return 2
