"""Memory and start-up of the daemon's process tree, started as systemd starts it.

    .venv/bin/python benchmarks/bench_memory.py [--path robot|sim|both] [--starts 5]
        [--settle-s 15] [--soak-s 600] [--json OUT] [--markdown]

Two code paths, default settings otherwise (only ports, the state directory and, for the
robot, the devices are set):

* ``robot``: the robot's path. The camera is ``[devices] camera = "opencv"`` on an
  MJPEG-over-HTTP stream served by another process (``benchmarks/mjpeg_source.py``:
  ``SimCamera`` frames, JPEG as a UVC or IP camera sends them), the PIC is ``alice
  virtual-pic`` on a pty in another process (``[devices] pic = "serial"``).
* ``sim``: ``alice run --sim`` (SimCamera and VirtualPic inside the daemon).

Each start execs ``alice run`` with ``NOTIFY_SOCKET`` set to a unix datagram socket this
script listens on; READY is the time from just before the exec to the ``READY=1`` datagram,
and at READY the CPU time (user + system) each process of the tree has used so far is read
from ``/proc/<pid>/stat``, then ``GET /health`` is sent and the time from the exec to its
answer is "API answers" (READY does not wait for the API process to serve: the request
waits in the socket's backlog until it does). On a busy machine the wall time is mostly
waiting for a core; the CPU time is the start-up's own cost.
The daemon is stopped with SIGTERM after each start; ``--starts`` starts give the median.
Before the first start alice's bytecode is compiled (``compileall``, as ``pip install`` does
on the robot) and the daemon may write it: with ``PYTHONDONTWRITEBYTECODE=1`` in the
environment (as on the development VM) and an editable install, every start would
otherwise compile alice from source (~0.1–0.2 s of CPU the robot never pays);
``--source-only`` measures that way.
The baseline, measured in the same run and the same way, is the time from exec to the end
of ``import numpy, cv2, zenoh, pydantic`` in a bare interpreter (and its memory): what any
daemon built on those libraries pays before its own code runs.

On the last start of each path the tree is left running: ``--settle-s`` after READY every
process of it is read from ``/proc/<pid>/smaps_rollup`` (RSS, PSS, USS = private clean +
private dirty), named by what it is (daemon, API child, fork server, coverage worker,
resource tracker), and read again after ``--soak-s`` more seconds (default 600: the 10-min
growth figure; 0 skips it). ``--json`` writes every figure, ``--markdown`` prints the
tables ready to paste into docs/BENCHMARKS.md.

PSS divides a page among the processes that map it: another process running from the same
venv at the same time (a second daemon, a test) lowers every figure. Run nothing else from
it meanwhile, or run the bench from a copy (``cp -a .venv /tmp/bench-venv`` and
``/tmp/bench-venv/bin/python benchmarks/bench_memory.py``: its files are other inodes).
"""

from __future__ import annotations

import argparse
import contextlib
import http.client
import json
import os
import platform
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import IO, Any

REPO = Path(__file__).resolve().parent.parent
PY = sys.executable
BASELINE_IMPORTS = "numpy, cv2, zenoh, pydantic"
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0
KIB_PER_MIB = 1024.0


# ---------------------------------------------------------------------------- /proc
@dataclass(frozen=True)
class Memory:
    """One process's memory in KiB, from ``/proc/<pid>/smaps_rollup``."""

    rss_kib: int
    pss_kib: int
    uss_kib: int  # Private_Clean + Private_Dirty: what the process alone holds

    @staticmethod
    def read(pid: int) -> Memory:
        fields: dict[str, int] = {}
        with open(f"/proc/{pid}/smaps_rollup", encoding="ascii") as f:
            for line in f:
                name, _, rest = line.partition(":")
                parts = rest.split()
                if len(parts) == 2 and parts[1] == "kB":
                    fields[name] = int(parts[0])
        return Memory(
            fields["Rss"], fields["Pss"], fields["Private_Clean"] + fields["Private_Dirty"]
        )


def cpu_s(pid: int) -> float:
    """User + system CPU seconds ``pid`` has used (its own threads, not its children)."""
    stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    fields = stat.rpartition(")")[2].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def tree_cpu_s(root: int) -> dict[str, float]:
    """CPU seconds used so far by each role of the tree (a load-proof start-up cost: wall
    time on a busy machine is mostly waiting for a core)."""
    used: dict[str, float] = {}
    for pid in tree(root):
        with contextlib.suppress(OSError, IndexError, ValueError):
            name = role(pid, root)
            used[name] = used.get(name, 0.0) + cpu_s(pid)
    return used


def _ppid(pid: int) -> int | None:
    try:
        stat = Path(f"/proc/{pid}/stat").read_text(encoding="ascii")
    except OSError:
        return None
    return int(stat.rpartition(")")[2].split()[1])  # the name may hold spaces and ')'


def cmdline(pid: int) -> list[str]:
    try:
        raw = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return []
    return [part.decode(errors="replace") for part in raw.split(b"\0") if part]


def tree(root: int) -> list[int]:
    """``root`` and all its descendants, parents before children."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            parent = _ppid(int(entry))
            if parent is not None:
                children.setdefault(parent, []).append(int(entry))
    order, todo = [], [root]
    while todo:
        pid = todo.pop(0)
        order.append(pid)
        todo.extend(sorted(children.get(pid, [])))
    return order


def role(pid: int, root: int) -> str:
    """What a process of the daemon's tree is, from its command line and its parent."""
    if pid == root:
        return "daemon"
    words = " ".join(cmdline(pid))
    parent_words = " ".join(cmdline(_ppid(pid) or 0))
    with contextlib.suppress(OSError):
        if Path(f"/proc/{pid}/comm").read_text(encoding="ascii").strip() == "alice-coverage":
            return "coverage worker"
    if "alice.api.child" in words:
        return "API child"
    if "multiprocessing.resource_tracker" in words:
        return "resource tracker"
    if "multiprocessing.forkserver" in words:
        # a worker forked by the fork server keeps the server's command line
        if "multiprocessing.forkserver" in parent_words:
            return "coverage worker"
        return "fork server"
    if "multiprocessing.spawn" in words or "alice.service.coverage_worker" in words:
        return "coverage worker"
    return " ".join(words.split()[:3]) or f"pid {pid}"


@dataclass
class ProcessFigures:
    pid: int
    role: str
    settled: Memory
    soaked: Memory | None = None

    @property
    def growth_kib(self) -> int | None:
        return None if self.soaked is None else self.soaked.rss_kib - self.settled.rss_kib


def read_tree(root: int) -> list[ProcessFigures]:
    figures = []
    for pid in tree(root):
        with contextlib.suppress(OSError, KeyError):
            figures.append(ProcessFigures(pid, role(pid, root), Memory.read(pid)))
    return figures


# ---------------------------------------------------------------------------- helpers
def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


EXTRA_ENV: dict[str, str] = {}  # --env: for the daemon only (a lever to try)


MEASURE = {"source_only": False}  # --source-only: alice compiled from source at every start


def clean_env() -> dict[str, str]:
    """This environment without ALICE_ settings (they would change the defaults)."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("ALICE_")}
    env.pop("NOTIFY_SOCKET", None)
    env.pop("WATCHDOG_USEC", None)
    if not MEASURE["source_only"]:
        env.pop("PYTHONDONTWRITEBYTECODE", None)  # the robot's install has bytecode
    return env


def compile_alice() -> str:
    """Compile the bytecode of the alice package the daemon imports, as ``pip install``
    does; its directory. (The daemon runs in this script's tree, which comes first on the
    path of its ``python -m`` and ``-c`` children: to measure another commit, run that
    tree's copy of this script.)"""
    code = (
        "import alice, compileall, os, sys; d = os.path.dirname(alice.__file__);"
        " ok = compileall.compile_dir(d, quiet=1); print(d); sys.exit(0 if ok else 1)"
    )
    out = subprocess.run(
        [PY, "-c", code],
        env=clean_env() | EXTRA_ENV,
        capture_output=True,
        text=True,
        check=True,
        cwd=REPO,
    )
    return out.stdout.strip()


def load_average() -> tuple[float, float, float]:
    return os.getloadavg()


@contextlib.contextmanager
def helper_process(argv: list[str], log: IO[str]) -> Iterator[tuple[subprocess.Popen[str], str]]:
    """A process that prints one line (its address) once it serves; stopped on exit."""
    proc = subprocess.Popen(
        argv, stdout=subprocess.PIPE, stderr=log, text=True, env=clean_env(), cwd=REPO
    )
    try:
        assert proc.stdout is not None
        line = proc.stdout.readline().strip()
        if not line:
            raise RuntimeError(f"{' '.join(argv)} exited before printing its address")
        yield proc, line
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def write_config(work: Path, camera_url: str | None, pic_path: str | None, api_port: int) -> Path:
    """Default settings but for ports, the state directory and (robot) the devices."""
    lines = []
    if camera_url is not None and pic_path is not None:
        lines += [
            "[devices]",
            'camera = "opencv"',
            f'camera_source = "{camera_url}"',
            'pic = "serial"',
            "",
            "[servo]",
            f'device = "{pic_path}"',
            "",
        ]
    lines += [
        "[api]",
        f"port = {api_port}",
        "",
        "[telemetry.zenoh]",
        f'listen = ["tcp/127.0.0.1:{free_port()}"]',
        "",
        "[store]",
        f'directory = "{work / "state"}"',
    ]
    config = work / "alice.toml"
    config.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return config


# ---------------------------------------------------------------------------- one start
@dataclass
class Start:
    ready_s: float
    api_answer_s: float  # exec → the answer to a GET /health sent at READY
    exit_status: int | None
    cpu_at_ready_s: dict[str, float]  # CPU (user + system) each role had used by READY


class Notified:
    """A unix datagram socket standing in for systemd's notify socket."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(str(path))

    def wait_for(self, word: str, deadline_s: float, proc: subprocess.Popen[Any]) -> float:
        """monotonic time at which a datagram with ``word`` came (RuntimeError if none)."""
        start_s = time.monotonic()
        while time.monotonic() < deadline_s:
            self.sock.settimeout(0.2)
            try:
                message = self.sock.recv(65536).decode(errors="replace")
            except TimeoutError:
                if proc.poll() is not None:
                    msg = f"the daemon exited ({proc.returncode}) before {word}"
                    raise RuntimeError(msg) from None
                continue
            if word in message.split("\n"):
                return time.monotonic()
        raise RuntimeError(f"no {word} within {deadline_s - start_s:.0f} s")

    def close(self) -> None:
        self.sock.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()


def api_answered(port: int) -> float:
    """monotonic time at which ``GET /health`` sent now was answered (any HTTP status)."""
    connection = http.client.HTTPConnection("127.0.0.1", port, timeout=READY_TIMEOUT_S)
    try:
        connection.request("GET", "/health")
        connection.getresponse().read()
    finally:
        connection.close()
    return time.monotonic()


def start_daemon(
    config: Path,
    notify: Notified,
    log: IO[str],
    sim: bool,
    api_port: int,
    *,
    ready_timeout_s: float = READY_TIMEOUT_S,
) -> tuple[subprocess.Popen[bytes], float, dict[str, float], float]:
    env = clean_env() | EXTRA_ENV
    env["NOTIFY_SOCKET"] = str(notify.path)
    # bin/alice as systemd's ExecStart runs it (deploy/alice.service), by this interpreter
    argv = [PY, str(Path(PY).with_name("alice")), "run", "--config", str(config)]
    if sim:
        argv.append("--sim")
    t0 = time.monotonic()
    proc = subprocess.Popen(
        argv, env=env, stdout=log, stderr=log, stdin=subprocess.DEVNULL, cwd=REPO
    )
    ready_t = notify.wait_for("READY=1", t0 + ready_timeout_s, proc)
    cpu = tree_cpu_s(proc.pid)
    return proc, ready_t - t0, cpu, api_answered(api_port) - t0


def stop_daemon(proc: subprocess.Popen[bytes]) -> int | None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
    try:
        return proc.wait(STOP_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        return None


# ---------------------------------------------------------------------------- baseline
def baseline(starts: int) -> dict[str, Any]:
    """exec → imported, and the memory, of a bare interpreter importing the libraries."""
    code = f"import {BASELINE_IMPORTS}; print('imported', flush=True); import sys; sys.stdin.read()"
    times, cpus, memory = [], [], None
    for _ in range(starts):
        t0 = time.monotonic()
        proc = subprocess.Popen(
            [PY, "-c", code],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=clean_env(),
        )
        assert proc.stdout is not None and proc.stdin is not None
        if proc.stdout.readline().strip() != "imported":
            raise RuntimeError(f"the baseline interpreter failed to import {BASELINE_IMPORTS}")
        times.append(time.monotonic() - t0)
        cpus.append(cpu_s(proc.pid))
        memory = Memory.read(proc.pid)
        proc.stdin.close()
        proc.wait(10)
    assert memory is not None
    return {
        "imports": BASELINE_IMPORTS,
        "ready_s": times,
        "cpu_s": cpus,
        "memory": asdict(memory),
    }


# ---------------------------------------------------------------------------- one path
@dataclass
class PathResult:
    path: str
    command: str
    starts: list[Start] = field(default_factory=list)
    processes: list[ProcessFigures] = field(default_factory=list)
    soak_s: float = 0.0
    samples: list[tuple[float, int, int]] = field(default_factory=list)  # (t, RSS, PSS) KiB

    @property
    def ready_median_s(self) -> float:
        return statistics.median(s.ready_s for s in self.starts)

    def cpu_median_s(self) -> dict[str, float]:
        """Median CPU by READY per role, and ``total`` (the median of the starts' sums)."""
        roles = sorted({r for s in self.starts for r in s.cpu_at_ready_s})
        medians = {
            r: statistics.median(s.cpu_at_ready_s.get(r, 0.0) for s in self.starts) for r in roles
        }
        medians["total"] = statistics.median(sum(s.cpu_at_ready_s.values()) for s in self.starts)
        return medians

    def as_json(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "command": self.command,
            "starts": [asdict(s) for s in self.starts],
            "ready_median_s": self.ready_median_s,
            "api_answer_median_s": statistics.median(s.api_answer_s for s in self.starts),
            "cpu_at_ready_median_s": self.cpu_median_s(),
            "processes": [
                {
                    "pid": p.pid,
                    "role": p.role,
                    "settled": asdict(p.settled),
                    "soaked": asdict(p.soaked) if p.soaked else None,
                    "growth_kib": p.growth_kib,
                }
                for p in self.processes
            ],
            "soak_s": self.soak_s,
            "tree_samples_kib": self.samples,
        }


def measure_path(path: str, args: argparse.Namespace, work: Path, log: IO[str]) -> PathResult:
    sim = path == "sim"
    with contextlib.ExitStack() as stack:
        camera_url = pic_path = None
        if not sim:
            _, camera_url = stack.enter_context(
                helper_process([PY, str(REPO / "benchmarks" / "mjpeg_source.py")], log)
            )
            pic_link = work / "pic"
            _, pic_path = stack.enter_context(
                helper_process(
                    [PY, "-m", "alice", "virtual-pic", "--link", str(pic_link)],
                    log,
                )
            )
        api_port = free_port()
        config = write_config(work, camera_url, pic_path, api_port)
        command = f"alice run --config alice.toml{' --sim' if sim else ''}"
        if not sim:
            command += (
                " (camera: MJPEG over HTTP from benchmarks/mjpeg_source.py; PIC: alice virtual-pic)"
            )
        result = PathResult(path, command)
        notify = Notified(work / "notify.sock")
        stack.callback(notify.close)
        for k in range(args.starts):
            proc, ready_s, cpu, api_s = start_daemon(
                config, notify, log, sim, api_port, ready_timeout_s=args.ready_timeout_s
            )
            last = k == args.starts - 1
            try:
                if last:
                    observe(proc.pid, result, args)
            finally:
                status = stop_daemon(proc)
            result.starts.append(Start(ready_s, api_s, status, cpu))
            print(
                f"  {path} start {k + 1}: READY {ready_s:.3f} s, API answers {api_s:.3f} s,"
                f" CPU by READY {sum(cpu.values()):.2f} s, exit {status}",
                flush=True,
            )
        return result


def observe(root: int, result: PathResult, args: argparse.Namespace) -> None:
    """Memory of the tree ``settle_s`` after READY, and RSS again after ``soak_s``."""
    time.sleep(args.settle_s)
    result.processes = read_tree(root)
    t0 = time.monotonic()
    result.samples.append(_tree_sample(result.processes, 0.0))
    if args.soak_s <= 0:
        return
    step_s = max(1.0, min(60.0, args.soak_s / 10))
    while (elapsed := time.monotonic() - t0) < args.soak_s:
        time.sleep(min(step_s, args.soak_s - elapsed))
        now = []
        for p in result.processes:
            with contextlib.suppress(OSError, KeyError):
                now.append(ProcessFigures(p.pid, p.role, Memory.read(p.pid)))
        result.samples.append(_tree_sample(now, time.monotonic() - t0))
    for p in result.processes:
        with contextlib.suppress(OSError, KeyError):
            p.soaked = Memory.read(p.pid)
    result.soak_s = time.monotonic() - t0


def _tree_sample(processes: list[ProcessFigures], t_s: float) -> tuple[float, int, int]:
    return (
        round(t_s, 1),
        sum(p.settled.rss_kib for p in processes),
        sum(p.settled.pss_kib for p in processes),
    )


# ---------------------------------------------------------------------------- report
def mib(kib: int) -> str:
    return f"{kib / KIB_PER_MIB:.1f}"


def table_rows(result: PathResult) -> list[list[str]]:
    rows = []
    for p in result.processes:
        growth = "" if p.growth_kib is None else f"{p.growth_kib / KIB_PER_MIB:+.2f}"
        s = p.settled
        rows.append([p.role, str(p.pid), mib(s.rss_kib), mib(s.pss_kib), mib(s.uss_kib), growth])
    total = [sum(getattr(p.settled, f) for p in result.processes) for f in Memory.__annotations__]
    grown = [p.growth_kib for p in result.processes if p.growth_kib is not None]
    growth = f"{sum(grown) / KIB_PER_MIB:+.2f}" if grown else ""
    rows.append(["**tree**", "", *(f"**{mib(t)}**" for t in total), growth])
    return rows


def report(results: list[PathResult], base: dict[str, Any], meta: dict[str, Any], md: bool) -> str:
    out = []
    base_ready = statistics.median(base["ready_s"])
    bm = base["memory"]
    head = ["process", "pid", "RSS MiB", "PSS MiB", "USS MiB", "RSS growth MiB"]
    for r in results:
        soak = f", RSS growth over {r.soak_s:.0f} s" if r.soak_s else ""
        out.append(f"{r.path}: `{r.command}` — memory {meta['settle_s']:g} s after READY{soak}")
        rows = table_rows(r)
        if md:
            out.append("| " + " | ".join(head) + " |")
            out.append("|---|---:|---:|---:|---:|---:|")
            out += ["| " + " | ".join(row) + " |" for row in rows]
        else:
            widths = [max(len(x) for x in col) for col in zip(head, *rows, strict=True)]
            out.append("  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)))
            for row in rows:
                out.append(
                    "  ".join(x.replace("*", "").ljust(w) for x, w in zip(row, widths, strict=True))
                )
        readies = ", ".join(f"{s.ready_s:.2f}" for s in r.starts)
        out.append(
            f"READY (exec → READY=1), median of {len(r.starts)}: {r.ready_median_s:.2f} s"
            f" ({readies})"
        )
        answers = ", ".join(f"{s.api_answer_s:.2f}" for s in r.starts)
        api_median = statistics.median(s.api_answer_s for s in r.starts)
        out.append(
            f"API answers a GET /health sent at READY (exec → answer), median: {api_median:.2f} s"
            f" ({answers})"
        )
        cpu = r.cpu_median_s()
        parts = ", ".join(f"{k} {v:.2f}" for k, v in cpu.items() if k != "total")
        out.append(f"CPU used by READY (user + system), median: {cpu['total']:.2f} s ({parts})")
        out.append("")
    out.append(
        f"baseline: exec → `import {base['imports']}` done, median of {len(base['ready_s'])}:"
        f" {base_ready:.2f} s, CPU {statistics.median(base['cpu_s']):.2f} s;"
        f" RSS {mib(bm['rss_kib'])} / PSS {mib(bm['pss_kib'])} / USS {mib(bm['uss_kib'])} MiB"
    )
    la0, la1 = meta["load_before"], meta["load_after"]
    out.append(
        f"machine: {meta['cpus']} CPUs, {meta['machine']}, Python {meta['python']};"
        f" load average (1/5/15 min) {la0[0]:.2f}/{la0[1]:.2f}/{la0[2]:.2f} at the start,"
        f" {la1[0]:.2f}/{la1[1]:.2f}/{la1[2]:.2f} at the end; {meta['commit']};"
        f" alice bytecode {meta['bytecode']}"
    )
    if meta["env"]:
        out.append("daemon environment: " + " ".join(f"{k}={v}" for k, v in meta["env"].items()))
    return "\n".join(out)


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "-C", str(REPO), "describe", "--always", "--dirty"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return out.stdout.strip()


def _exit_on_sigterm(_signum: int, _frame: object) -> None:
    raise SystemExit(143)  # unwinds: the daemon and the helper processes are stopped


def main() -> int:
    signal.signal(signal.SIGTERM, _exit_on_sigterm)
    parser = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    parser.add_argument("--path", choices=["robot", "sim", "both"], default="both")
    parser.add_argument("--starts", type=int, default=5, help="starts per path (READY median)")
    parser.add_argument("--settle-s", type=float, default=15.0, help="READY → memory read")
    parser.add_argument("--soak-s", type=float, default=600.0, help="then RSS again (0: skip)")
    parser.add_argument(
        "--ready-timeout-s",
        type=float,
        default=READY_TIMEOUT_S,
        help="give up on a start after this long without READY (a busy machine needs more)",
    )
    parser.add_argument("--json", help="also write every figure here")
    parser.add_argument("--markdown", action="store_true", help="print markdown tables")
    parser.add_argument("--log", help="the daemons' output (default: a temporary file)")
    parser.add_argument("--label", help="what was measured (default: git describe of the tree)")
    parser.add_argument(
        "--source-only",
        action="store_true",
        help="no bytecode for alice if PYTHONDONTWRITEBYTECODE is set (the old measurement)",
    )
    parser.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="set for the daemon only, e.g. MALLOC_ARENA_MAX=2 (repeatable)",
    )
    args = parser.parse_args()
    for item in args.env:
        name, sep, value = item.partition("=")
        if not sep or not name:
            parser.error(f"--env wants NAME=VALUE; got {item!r}")
        EXTRA_ENV[name] = value
    if args.starts < 1 or args.settle_s < 0 or args.soak_s < 0:
        parser.error("--starts must be >= 1 and --settle-s, --soak-s >= 0")
    MEASURE["source_only"] = args.source_only
    bytecode = "as the environment has it" if args.source_only else f"compiled: {compile_alice()}"
    paths = ["robot", "sim"] if args.path == "both" else [args.path]
    meta: dict[str, Any] = {
        "cpus": os.cpu_count(),
        "machine": platform.machine(),
        "python": platform.python_version(),
        "commit": args.label or git_commit(),
        "env": dict(EXTRA_ENV),
        "settle_s": args.settle_s,
        "bytecode": bytecode,
        "load_before": load_average(),
    }
    with tempfile.TemporaryDirectory(prefix="bench-memory-") as tmp:
        log_path = Path(args.log) if args.log else Path(tmp) / "daemon.log"
        with open(log_path, "w", encoding="utf-8") as log:
            print(f"baseline: {args.starts} × import {BASELINE_IMPORTS}", flush=True)
            base = baseline(args.starts)
            results = []
            for path in paths:
                work = Path(tmp) / path
                work.mkdir()
                print(f"{path}: {args.starts} starts, the last observed", flush=True)
                try:
                    results.append(measure_path(path, args, work, log))
                except RuntimeError as exc:
                    log.flush()
                    tail = log_path.read_text(encoding="utf-8")[-3000:]
                    print(f"{path}: {exc}\n--- the daemons' output, last lines ---\n{tail}")
                    return 1
    meta["load_after"] = load_average()
    print()
    print(report(results, base, meta, args.markdown))
    if args.json:
        payload = {"meta": meta, "baseline": base, "paths": [r.as_json() for r in results]}
        Path(args.json).write_text(json.dumps(payload, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
