"""Test helpers: throw-away workspaces with toy stages, and running ``mfm`` in them."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
#: What may not be committed (the licensed checkpoint, the dissertation): beside the checkout,
#: or where MFM_SHARED points (the bare-clone test points it at an empty folder).
SHARED = Path(os.environ.get("MFM_SHARED") or REPO.parent / "shared")


def pytest_configure(config):
    config.addinivalue_line("markers", "smoke: uses the whole smoke pipeline (the session's "
                                       "smoke workspace); `make test-fast` leaves these out")


def pytest_collection_modifyitems(config, items):
    """Tests sharing a session fixture that builds a workspace run on one xdist worker (each
    worker would build its own): the smoke pipeline's, and the tiny ch3 recording's."""
    for item in items:
        names = getattr(item, "fixturenames", ())
        if "smoke" in names:
            item.add_marker(pytest.mark.smoke)
            item.add_marker(pytest.mark.xdist_group("smoke"))
        elif "tiny_ch3" in names:
            item.add_marker(pytest.mark.xdist_group("tiny_ch3"))


def _as_in_a_terminal() -> None:
    """SIGINT and SIGQUIT as a command typed at a terminal has them. A suite started in the
    background (`nohup make test &`) runs with both ignored, and a child inherits that, so a
    test sending SIGINT would see it ignored; SIGHUP stays as it is (nohup's, on purpose)."""
    import signal

    for sig in (signal.SIGINT, signal.SIGQUIT):
        signal.signal(sig, signal.SIG_DFL)


class Workspace:
    """A workspace folder with its own params.toml and toy stage package ``toy``."""

    def __init__(self, root: Path):
        self.root = root
        (root / "toy").mkdir(parents=True, exist_ok=True)
        (root / "toy" / "__init__.py").write_text("")
        (root / "counts").mkdir(exist_ok=True)

    def write(self, rel: str, text: str) -> Path:
        p = self.root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(textwrap.dedent(text).lstrip())
        return p

    def params(self, text: str, registry: str = "toy.registry") -> None:
        self.write("params.toml", textwrap.dedent(text).lstrip()
                   + f'\n[mfm]\nregistry = "{registry}"\n')

    def mfm(self, *args: str, check: bool = True, timeout: float = 120,
            env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
        full_env = {**os.environ, "PYTHONPATH": str(REPO), **(env or {})}
        r = subprocess.run([sys.executable, "-m", "pipeline", *args], cwd=self.root,
                           capture_output=True, text=True, timeout=timeout, env=full_env)
        if check and r.returncode != 0:
            raise AssertionError(f"mfm {' '.join(args)} exited {r.returncode}\n"
                                 f"stdout:\n{r.stdout}\nstderr:\n{r.stderr}")
        return r

    def popen(self, *args: str) -> subprocess.Popen[str]:
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        return subprocess.Popen([sys.executable, "-m", "pipeline", *args], cwd=self.root,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                                env=env, start_new_session=True, preexec_fn=_as_in_a_terminal)

    def count(self, stage: str) -> int:
        """How many times a toy stage body ran (toy stages append a line per run)."""
        p = self.root / "counts" / stage
        return len(p.read_text().splitlines()) if p.exists() else 0

    def counts(self, *stages: str) -> dict[str, int]:
        return {s: self.count(s) for s in stages}

    def lock(self) -> dict:
        return json.loads((self.root / "artifacts" / "mfm.lock").read_text())

    def out(self, stage: str, rel: str) -> Path:
        return self.root / "artifacts" / stage / rel


def toy_workspace(root: Path, module: str, text: str, params: str = "") -> Workspace:
    """A workspace whose registry is one toy module ``toy/<module>.py`` holding ``text``."""
    ws = Workspace(root)
    ws.write(f"toy/{module}.py", text)
    ws.write("toy/registry.py", f"import toy.{module}  # noqa\n")
    ws.params(params)
    return ws


#: A toy pipeline: gen -> square@{p,q} -> total, plus an independent `side` stage.
#: Each stage counts its runs in counts/<name> so tests can see what ran.
TOY = {
    "toy/common.py": """
        from pathlib import Path

        def bump(ctx):
            p = Path(ctx.root) / "counts" / ctx.name
            with open(p, "a") as f:
                f.write("run\\n")
    """,
    "toy/gen.py": """
        from pipeline import stage
        from toy.common import bump

        @stage("gen", params=["gen.n"], outputs=["x.txt"])
        def gen(ctx):
            bump(ctx)
            (ctx.out / "x.txt").write_text(str(ctx.params["gen.n"]))
            ctx.metrics({"n": ctx.params["gen.n"]})
    """,
    "toy/square.py": """
        from pipeline import stage
        from toy.common import bump

        @stage("square", foreach=["p", "q"], inputs=["gen"], params=["square.offset"],
               outputs=["y.txt"])
        def square(ctx):
            bump(ctx)
            x = int(ctx.input("gen", "x.txt").read_text())
            (ctx.out / "y.txt").write_text(f"{ctx.item} {x * x + ctx.params['square.offset']}")
    """,
    "toy/total.py": """
        from pipeline import stage
        from toy.common import bump

        @stage("total", inputs=["square"], outputs=["sum.txt", "parts/"])
        def total(ctx):
            bump(ctx)
            vals = [ctx.input(f"square@{i}", "y.txt").read_text().split()[1] for i in "pq"]
            (ctx.out / "sum.txt").write_text(str(sum(int(v) for v in vals)))
            (ctx.out / "parts").mkdir()
            for i, v in zip("pq", vals):
                (ctx.out / "parts" / f"{i}.txt").write_text(v)
    """,
    "toy/side.py": """
        from pipeline import stage
        from toy.common import bump

        @stage("side", params=["side.word"], outputs=["w.txt"])
        def side(ctx):
            bump(ctx)
            (ctx.out / "w.txt").write_text(ctx.params["side.word"])
    """,
    "toy/registry.py": """
        import toy.gen, toy.square, toy.total, toy.side  # noqa: F401
    """,
}

TOY_PARAMS = """
    seed = 0
    threads = 1
    unrelated = 5

    [gen]
    n = 3

    [square]
    offset = 1

    [side]
    word = "hello"

    [profile.smoke]
    gen.n = 2

    [profile.paper]
"""


@pytest.fixture
def ws(tmp_path: Path) -> Workspace:
    w = Workspace(tmp_path / "ws")
    for rel, text in TOY.items():
        w.write(rel, text)
    w.params(TOY_PARAMS)
    return w


@pytest.fixture
def empty_ws(tmp_path: Path) -> Workspace:
    return Workspace(tmp_path / "ws")


def project_workspace(root: Path) -> Workspace:
    """A scratch workspace running this project's own stages and params.toml."""
    root.mkdir(parents=True)
    (root / "params.toml").write_text((REPO / "params.toml").read_text())
    (root / "stages").symlink_to(REPO / "stages")
    w = Workspace.__new__(Workspace)
    w.root = root
    return w


#: The simulated presses the press stage always evaluates beside a lab's, cut to two presses of
#: one finger: tests of the lab path (tests/ingest) need them present, not the paper's 3 x 60.
FEW_SIM_PRESSES = ("--set", "tactile.protocol.presses.presses=2",
                   "--set", 'tactile.protocol.presses.fingers=["index"]')

TINY_CH3 = ["--set", "tactile.protocol.ch3.sessions=2", "--set",
            "tactile.protocol.ch3.angle_step_deg=120.0", "--set",
            "tactile.protocol.ch3.replicates=1", "--set", "tactile.protocol.ch3.speeds=[0.04]"]


@pytest.fixture(scope="session")
def tiny_ch3(tmp_path_factory) -> Workspace:
    """A project workspace with a tiny ch3 recording: 2 sessions of 3 trials (0, 120, 240 deg)."""
    ws = project_workspace(tmp_path_factory.mktemp("tiny") / "ws")
    ws.mfm("run", "tactile.record@ch3", "--profile", "paper", "--workers", "2", *TINY_CH3,
           timeout=600)
    return ws


@pytest.fixture(scope="session")
def lab_bags(tiny_ch3, tmp_path_factory):
    """tiny_ch3's two sessions re-recorded as a lab's ROS 1 bags, and their mapping."""
    import ingest_fixtures as fx

    d = tmp_path_factory.mktemp("lab_bags")
    for s in (1, 2):
        fx.ros1_from_session(tiny_ch3.root / f"data_raw/tactile/ch3/session-0{s}.mcap",
                             d / f"lab-{s}.bag")
    (d / "ros1.toml").write_text(fx.ROS1_MAPPING)
    return d


def require(module: str, reason: str | None = None):
    """The module, or a skip that names it where it is not installed; under CI=true a missing
    required import fails instead (CI installs every extra: a skip there would hide a break)."""
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        import importlib

        try:
            return importlib.import_module(module)
        except ImportError as e:
            pytest.fail(f"{module} is not installed, and CI must have it ({e})")
    return pytest.importorskip(module, reason=reason)


CHECKPOINT = SHARED / "reference" / "icra19"


def require_checkpoint() -> None:
    """Skip where ../shared is not beside the checkout (a user's machine); fail in CI (CI=true),
    which has it, so a broken path never passes as a skip."""
    if (CHECKPOINT / "model.ckpt.index").exists():
        return
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(f"{CHECKPOINT}: the ICRA 2019 checkpoint is missing, and CI must have it")
    pytest.skip(f"the reference checkpoint is not in {CHECKPOINT}")


@pytest.fixture(scope="session")
def checkpoint() -> Path:
    """The ICRA 2019 checkpoint's folder, for every test that needs it (tests/bare_clone.py
    runs exactly the tests that request this fixture on a bare clone: each must skip by name)."""
    require_checkpoint()
    return CHECKPOINT


#: How the smoke workspace is built (a rerun in a copy must say the same to be up to date).
SMOKE_ARGS = ("--profile", "smoke", "--set", f'tactile.force_benchmark.checkpoint="{CHECKPOINT}"')


@pytest.fixture(scope="session")
def smoke(tmp_path_factory) -> Workspace:
    """The whole pipeline in the smoke profile, built once per test session (read it, or copy
    it with :func:`copy_workspace` before changing anything)."""
    ws = project_workspace(tmp_path_factory.mktemp("smoke") / "ws")
    # two stages at once: the smoke group is the suite's longest chain, and the DLO and the
    # tactile stages are independent (the outputs do not depend on the schedule: the manifest
    # test compares them with tests/smoke_manifest.json)
    ws.mfm("run", *SMOKE_ARGS, "--jobs", "2", timeout=1800)
    return ws


def copy_workspace(ws: Workspace, dest: Path) -> Workspace:
    """A copy of a workspace in another folder (links kept as links, as `cp -a` does)."""
    import shutil

    shutil.copytree(ws.root, dest, symlinks=True)
    w = Workspace.__new__(Workspace)
    w.root = dest
    return w


def stretch_time(factor: float):
    """An ``edit`` for :func:`rewrite_mcap`: every message's log time and header stamp (the
    first field of each of our messages, after the 4-byte CDR header) stretched by ``factor``
    from the first message's, as a log recorded at another rate would be."""
    import struct

    start: list[int] = []

    def edit(topic, t, p):
        if not start:
            start.append(t)
        nt = start[0] + int(round((t - start[0]) * factor))
        sec, nsec = struct.unpack_from("<iI", p, 4)
        st = start[0] + int(round((sec * 1_000_000_000 + nsec - start[0]) * factor))
        return nt, p[:4] + struct.pack("<iI", st // 1_000_000_000, st % 1_000_000_000) + p[12:]

    return edit


def rewrite_mcap(src: Path, dst: Path, edit, drop_topics: tuple[str, ...] = (),
                 metadata: dict[str, dict] | None = None) -> None:
    """Copy an MCAP log through ``edit(topic, time, payload)``, which returns the payload, a
    (time, payload) pair, or None to drop the message; ``drop_topics`` removes whole channels;
    ``metadata`` updates fields of the named metadata records. Schemas and encoding stay as
    they were."""
    from stages.logs.mcap_io import RawLogWriter
    from stages.logs.reader import scan_mcap

    scan = scan_mcap(src)
    topics = {t: s for t, s in scan.all_topics.items() if t not in drop_topics}
    msgs = sorted((t, i, topic, p) for i, (topic, td) in enumerate(scan.topics.items())
                  if topic in topics
                  for t, p in zip(td.log_time.tolist(), td.payloads, strict=True))
    out = []
    for t, _i, topic, p in msgs:
        r = edit(topic, t, p)
        if r is not None:
            out.append((topic, *(r if isinstance(r, tuple) else (t, r))))
    with open(dst, "wb") as f:
        w = RawLogWriter(f, topics)
        for name, meta in scan.metadata.items():
            w.metadata(name, {**meta, **(metadata or {}).get(name, {})})
        for topic, t, p in out:
            w.write(topic, t, p)
        w.finish()


# -- shared by the fault tests of every package ----------------------------------------------------


def sha(path: Path) -> str:
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()


def outputs_of(ws: Workspace, stage: str) -> dict[str, str]:
    """{file: sha256} of a stage's current view (what a user reads)."""
    view = ws.root / "artifacts" / stage
    return {p.relative_to(view).as_posix(): sha(p) for p in sorted(view.rglob("*"))
            if p.is_file()}


def replace_raw(path: Path, data: bytes) -> bytes:
    """Overwrite a raw log (recorded files are read-only) and return its old bytes."""
    old = path.read_bytes()
    os.chmod(path, 0o644)
    path.write_bytes(data)
    return old


#: A recording stage and its reader (the engine's recording rules; used by several test files).
RECORDING = """
    from pathlib import Path
    from pipeline import stage
    from toy.common import bump

    @stage("record", recording=True, params=["rec.n"], outputs=["sim/session.txt", "sim/more/"])
    def record(ctx):
        bump(ctx)
        (ctx.out / "sim").mkdir()
        (ctx.out / "sim" / "session.txt").write_text(f"recorded {ctx.params['rec.n']}")
        (ctx.out / "sim" / "more").mkdir()
        (ctx.out / "sim" / "more" / "a.txt").write_text("a")

    @stage("use", inputs=["record"], outputs=["u.txt"])
    def use(ctx):
        bump(ctx)
        (ctx.out / "u.txt").write_text(ctx.input("record", "sim/session.txt").read_text())
"""


def toy(root: Path) -> Workspace:
    """A workspace with the toy pipeline (TOY) and its params."""
    w = Workspace(root)
    for rel, text in TOY.items():
        w.write(rel, text)
    w.params(TOY_PARAMS)
    return w


# --- processes a test starts and must see end ----------------------------------------------

#: A toy stage whose map naps (MFM_NAP seconds) in two pool workers; each process leaves its pid
#: in MFM_PIDS (stage-<pid>, worker-<pid>), so a test can check they all end.
SLOW = """
    import os, time
    from pathlib import Path
    from pipeline import stage

    def nap(i):
        Path(os.environ["MFM_PIDS"], f"worker-{os.getpid()}").write_text("")
        time.sleep(float(os.environ.get("MFM_NAP", "60")))
        return i

    @stage("slow", outputs=["done.txt"])
    def slow(ctx):
        Path(os.environ["MFM_PIDS"], f"stage-{os.getpid()}").write_text("")
        ctx.map(nap, [1, 2])
        (ctx.out / "done.txt").write_text("finished")

    @stage("quick", outputs=["q.txt"])
    def quick(ctx):
        (ctx.out / "q.txt").write_text("q")
"""


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead for our purpose
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except OSError:
        return False


def all_gone(pids: list[int], within: float = 15.0) -> bool:
    deadline = time.time() + within
    while time.time() < deadline:
        if not any(alive(p) for p in pids):
            return True
        time.sleep(0.1)
    return False
