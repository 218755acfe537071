"""Process harness shared by the reliability scripts (``scripts/load_test.py``,
``scripts/fault_injection.py``) and their bounded versions in ``tests/reliability/``: a run's
folders (data, logs, cache), a Dask scheduler, ``dask worker`` processes and ``swabsim serve``
started as separate processes on loopback, each in its own process group with its log in a file,
the clients' job submission, the JSON report a script prints, and the job bodies and result
comparison used to check that a disturbed run equals an undisturbed one.

Not a library: nothing in ``swabsim`` imports it.
"""

from __future__ import annotations

import io
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx

__all__ = [
    "BENT_TUBE_END",
    "TERMINAL",
    "Proc",
    "auth_headers",
    "diff_results",
    "fetch_result",
    "free_port",
    "log_stderr",
    "make_workdir",
    "mixed_jobs",
    "normalise_arrays",
    "normalise_summary",
    "prepare_workdir",
    "print_report",
    "start_api",
    "start_cluster",
    "start_scheduler",
    "start_worker",
    "submit_jobs",
    "wait_workers",
    "worker_pids",
]

TERMINAL = ("succeeded", "failed", "cancelled")
#: the bent tube's target-ellipse centre (its nostril centre is the origin)
BENT_TUBE_END = [0.07968329839687371, 0.0, 0.010490505249950155]
BIN = Path(sys.executable).parent


# --- a run's folders and report ------------------------------------------------------------------


def make_workdir(path: str | None, prefix: str) -> Path:
    """``path``, or a new temporary folder named ``prefix...`` when it is None."""
    return Path(path or tempfile.mkdtemp(prefix=prefix))


def prepare_workdir(workdir: Path) -> tuple[Path, Path, dict]:
    """Make ``workdir``'s ``data`` and ``logs`` folders. Returns them and the environment of the
    processes started for the run: the service's own cache folder, ``workdir/cache``, so that its
    propagators are computed once, by this code, for the whole run."""
    workdir = Path(workdir)
    data, logs = workdir / "data", workdir / "logs"
    data.mkdir(parents=True, exist_ok=True)
    logs.mkdir(parents=True, exist_ok=True)
    return data, logs, {"SWABSIM_CACHE_DIR": str(workdir / "cache")}


def log_stderr(message: str) -> None:
    """A script's progress lines: on stderr, so that stdout is the JSON report alone."""
    print(message, file=sys.stderr, flush=True)


def print_report(rep: dict, workdir: Path, ok) -> int:
    """Print ``rep`` (with its ``workdir`` and the verdict ``ok(rep)``) as one JSON document;
    returns the script's exit code (1 if the checks failed)."""
    rep["workdir"] = str(workdir)
    rep["ok"] = ok(rep)
    print(json.dumps(rep, indent=1))
    return 0 if rep["ok"] else 1


# --- the processes --------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Proc:
    """A child process in its own session (so that killing its group reaches its children)."""

    name: str
    argv: list[str]
    log_path: Path
    env: dict = field(default_factory=dict)
    popen: subprocess.Popen | None = None

    def start(self) -> Proc:
        log = open(self.log_path, "ab")
        log.write(f"\n--- start {time.strftime('%H:%M:%S')} {' '.join(self.argv)}\n".encode())
        log.flush()
        self.popen = subprocess.Popen(
            self.argv,
            env={**os.environ, **self.env},
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
        )
        log.close()
        return self

    @property
    def pid(self) -> int:
        return self.popen.pid

    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def _group_alive(self) -> bool:
        try:
            os.killpg(self.popen.pid, 0)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def kill(self, sig: int = signal.SIGKILL, timeout: float = 20.0) -> None:
        """Signal the whole process group (a crash with SIGKILL) and wait until it is gone."""
        if self.popen is None:
            return
        try:
            os.killpg(self.popen.pid, sig)
        except ProcessLookupError:
            pass
        try:
            self.popen.wait(timeout)
        except subprocess.TimeoutExpired:
            os.killpg(self.popen.pid, signal.SIGKILL)
            self.popen.wait(10)
        t_end = time.monotonic() + timeout
        while self._group_alive() and time.monotonic() < t_end:
            time.sleep(0.05)
        if self._group_alive():
            os.killpg(self.popen.pid, signal.SIGKILL)

    def stop(self, timeout: float = 30.0) -> int | None:
        """Graceful stop (SIGTERM), then SIGKILL what is left; returns the exit code."""
        if self.popen is None:
            return None
        if self.alive():
            try:
                os.killpg(self.popen.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
            try:
                self.popen.wait(timeout)
            except subprocess.TimeoutExpired:
                pass
        rc = self.popen.poll()
        self.kill(signal.SIGKILL, timeout=10)
        return rc

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except OSError:
            return ""


def _env(data_dir: Path, extra: dict | None = None) -> dict:
    env = {
        "SWABSIM_DATA_DIR": str(data_dir),
        "SWABSIM_LOG_LEVEL": "INFO",
        "SWABSIM_LOG_JSON": "true",
        "PYTHONUNBUFFERED": "1",
    }
    # a shared cache folder (phantom tissue, fields) saves the workers minutes of rebuilding
    cache = os.environ.get("SWABSIM_CACHE_DIR")
    if cache:
        env["SWABSIM_CACHE_DIR"] = cache
    env.update(extra or {})
    return env


def _wait_port(host: str, port: int, proc: Proc, timeout: float) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if not proc.alive():
            raise RuntimeError(f"{proc.name} exited with {proc.popen.returncode}:\n{proc.log()[-3000:]}")
        with socket.socket() as s:
            s.settimeout(0.5)
            if s.connect_ex((host, port)) == 0:
                return
        time.sleep(0.1)
    raise RuntimeError(f"{proc.name} did not open {host}:{port} within {timeout} s:\n{proc.log()[-3000:]}")


def start_scheduler(
    logs: Path, data_dir: Path, port: int | None = None, allowed_failures: int = 20, env: dict | None = None
) -> tuple[Proc, str]:
    """``dask scheduler`` on loopback. ``allowed_failures``: how many worker deaths a task survives
    before Dask gives up on it (``distributed.scheduler.allowed-failures``; Dask's default is 3)."""
    port = port or free_port()
    p = Proc(
        "dask-scheduler",
        [str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        Path(logs) / "dask-scheduler.log",
        env=_env(
            data_dir, {**(env or {}), "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": str(allowed_failures)}
        ),
    ).start()
    _wait_port("127.0.0.1", port, p, 60)
    return p, f"tcp://127.0.0.1:{port}"


def start_worker(logs: Path, data_dir: Path, scheduler: str, name: str, env: dict | None = None) -> Proc:
    """One ``dask worker`` (a nanny and one single-threaded worker process; the nanny restarts the
    worker process when it dies)."""
    return Proc(
        name,
        [
            str(BIN / "dask"),
            "worker",
            scheduler,
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-dashboard",
            "--host",
            "127.0.0.1",
            "--name",
            name,
        ],
        Path(logs) / f"{name}.log",
        env=_env(data_dir, env),
    ).start()


def start_api(
    logs: Path,
    data_dir: Path,
    *,
    port: int | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    token: str | None = None,
    env: dict | None = None,
    ready_timeout: float = 120.0,
    name: str = "api",
) -> tuple[Proc, str]:
    """``swabsim serve --no-viewer`` on loopback: against ``scheduler`` when given, else with its own
    LocalCluster of ``workers`` processes. Returns once ``/ready`` answers 200."""
    port = port or free_port()
    extra = dict(env or {})
    if scheduler:
        extra["SWABSIM_DASK_SCHEDULER"] = scheduler
    if token:
        extra["SWABSIM_API_TOKEN"] = token
    argv = [
        sys.executable,
        "-m",
        "swabsim",
        "serve",
        "--no-viewer",
        "--port",
        str(port),
    ]
    if workers:
        argv += ["--workers", str(workers)]
    full_env = _env(data_dir, extra)
    if not token:
        full_env["SWABSIM_API_TOKEN"] = ""
    if not scheduler:
        full_env["SWABSIM_DASK_SCHEDULER"] = ""
    p = Proc(name, argv, Path(logs) / f"{name}.log", env=full_env).start()
    url = f"http://127.0.0.1:{port}"
    wait_ready(url, p, ready_timeout)
    return p, url


def wait_ready(url: str, proc: Proc | None = None, timeout: float = 120.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if proc is not None and not proc.alive():
            raise RuntimeError(f"{proc.name} exited with {proc.popen.returncode}:\n{proc.log()[-3000:]}")
        try:
            if httpx.get(url + "/ready", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.1)
    raise RuntimeError(f"{url} not ready after {timeout} s:\n{proc.log()[-3000:] if proc else ''}")


def worker_pids(scheduler: str) -> dict[str, int]:
    """worker address -> pid of its worker process (the nanny's child), asked through the scheduler."""
    from distributed import Client

    with Client(scheduler, timeout="10s", set_as_default=False) as c:
        return c.run(os.getpid)


def wait_workers(scheduler: str, n: int, timeout: float = 180.0) -> None:
    """Return once ``n`` workers have joined ``scheduler``."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        try:
            if len(worker_pids(scheduler)) >= n:
                return
        except Exception:
            pass
        time.sleep(0.5)
    raise RuntimeError(f"fewer than {n} dask workers joined within {timeout} s")


def start_cluster(
    logs: Path,
    data_dir: Path,
    n_workers: int,
    *,
    env: dict | None = None,
    allowed_failures: int = 20,
    wait: bool = False,
) -> tuple[Proc, str, list[Proc]]:
    """:func:`start_scheduler` and ``n_workers`` :func:`start_worker` named ``worker-0``, ...;
    with ``wait``, returns once they have all joined. Returns (scheduler, its address, workers);
    if anything fails, what was started is killed."""
    started: list[Proc] = []
    try:
        sched, addr = start_scheduler(logs, data_dir, allowed_failures=allowed_failures, env=env)
        started.append(sched)
        workers = []
        for i in range(n_workers):
            workers.append(start_worker(logs, data_dir, addr, f"worker-{i}", env=env))
            started.append(workers[-1])
        if wait:
            wait_workers(addr, n_workers)
    except BaseException:
        for p in reversed(started):
            p.kill()
        raise
    return sched, addr, workers


# --- the clients ----------------------------------------------------------------------------------


def auth_headers(token: str | None) -> dict:
    """The bearer-token header of a client (none without a token)."""
    return {"Authorization": f"Bearer {token}"} if token else {}


def submit_jobs(url: str, token: str | None, jobs, timeout: float = 30.0) -> list[str]:
    """POST each (kind, body) of ``jobs`` in turn; their ids. Any answer but 202 raises."""
    ids = []
    with httpx.Client(base_url=url, headers=auth_headers(token), timeout=timeout) as c:
        for kind, body in jobs:
            r = c.post(f"/api/v1/jobs/{kind}", json=body)
            if r.status_code != 202:
                raise RuntimeError(f"submit {kind} {body}: {r.status_code} {r.text}")
            ids.append(r.json()["id"])
    return ids


# --- the jobs -------------------------------------------------------------------------------------


def mixed_jobs(n: int = 50, seed: int = 0) -> list[tuple[str, dict]]:
    """``n`` small jobs of every study kind on the analytic bent tube, fixed seeds: simulations with
    varied forces and time limits (every tenth a longer one, so that faults hit running jobs), sweeps, optimisations, perturbation grids and spans. Each takes 0.05-3 s on one core."""
    import numpy as np

    rng = np.random.default_rng(seed)
    base = {"anatomy": "bent_tube", "nodes": 11}
    out: list[tuple[str, dict]] = []
    for i in range(n):
        r = i % 10
        if r in (0, 1, 2, 3, 4):
            body = {
                **base,
                "start": [0.0, 0.0, 0.0],
                "end": BENT_TUBE_END,
                "force": round(float(rng.uniform(0.01, 0.12)), 4),
                "time_limit": round(float(rng.uniform(0.05, 0.5)), 3),
                "nodes": int(rng.choice([11, 21])),
            }
            out.append(("simulate", body))
        elif r == 5:  # a longer one (about a second), so that faults hit running jobs
            body = {
                **base,
                "start": [0.0, 0.0, 0.0],
                "end": BENT_TUBE_END,
                "force": 0.01,
                "time_limit": round(float(rng.uniform(0.6, 1.0)), 2),
                "nodes": 31,
            }
            out.append(("simulate", body))
        elif r in (6, 7):
            out.append(
                (
                    "sweep",
                    {**base, "samples": int(rng.integers(6, 16)), "time_limit": 0.2, "bins": 2, "seed": i},
                )
            )
        elif r == 8:
            out.append(("optimize", {**base, "max_evaluations": 10, "time_limit": 0.2, "seed": i}))
        else:
            if (i // 10) % 2 == 0:
                out.append(
                    ("spans", {**base, "samples": int(rng.integers(6, 12)), "time_limit": 0.2, "seed": i})
                )
            else:
                out.append(
                    (
                        "perturb",
                        {
                            **base,
                            "grid": 2,
                            "time_limit": 0.2,
                            "modes": ["rotate_start"],
                            "center": {"start": [0.0, 0.0, 0.0], "end": BENT_TUBE_END},
                        },
                    )
                )
    return out


#: result fields that measure time or the moment of the run, not its outcome
VOLATILE = ("wall_time_s", "engine_time_s", "created_utc", "run_s", "queued_s")


def normalise_summary(obj):
    """The summary without timing fields (wall/engine time, creation stamps), as plain JSON."""
    if isinstance(obj, dict):
        return {k: normalise_summary(v) for k, v in obj.items() if not any(k.endswith(v_) for v_ in VOLATILE)}
    if isinstance(obj, list):
        return [normalise_summary(v) for v in obj]
    return obj


def normalise_arrays(npz: bytes | dict) -> dict:
    """NPZ bytes (or a name -> array dict) without the timing arrays, as name -> ndarray."""
    import numpy as np

    if isinstance(npz, (bytes, bytearray)):
        with np.load(io.BytesIO(npz), allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    else:
        arrays = {k: np.asarray(v) for k, v in (npz or {}).items()}
    return {k: v for k, v in arrays.items() if not any(k.endswith(v_) for v_ in VOLATILE)}


def fetch_result(client, job: dict) -> dict:
    """A succeeded job's result through the API (``client``: an ``httpx.Client`` on the API):
    the summary and the arrays without their timing fields, the figures and files as bytes."""
    jid = job["id"]
    names = job.get("result") or {}
    out = {"summary": None, "arrays": {}, "figures": {}, "files": {}, "status": {}}
    r = client.get(f"/api/v1/jobs/{jid}/result")
    out["status"]["summary"] = r.status_code
    if r.status_code == 200:
        out["summary"] = normalise_summary(r.json())
    if names.get("arrays"):
        r = client.get(f"/api/v1/jobs/{jid}/result/arrays")
        out["status"]["arrays"] = r.status_code
        if r.status_code == 200:
            out["arrays"] = normalise_arrays(r.content)
    for section in ("figures", "files"):
        for name in names.get(section, []):
            r = client.get(f"/api/v1/jobs/{jid}/result/{section}/{name}")
            out["status"][f"{section}/{name}"] = r.status_code
            out[section][name] = r.content if r.status_code == 200 else None
    return out


def diff_results(ref: dict, got: dict) -> list[str]:
    """Differences between two results of :func:`fetch_result` (empty: equal)."""
    import numpy as np

    problems = [f"{k} answered {v}" for k, v in got["status"].items() if v != 200]
    if got["summary"] != ref["summary"]:
        a, b = got["summary"] or {}, ref["summary"] or {}
        keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
        problems.append(f"summary differs in {keys[:8]}")
    if set(got["arrays"]) != set(ref["arrays"]):
        problems.append(f"array names differ: {sorted(set(got['arrays']) ^ set(ref['arrays']))}")
    for k in sorted(set(got["arrays"]) & set(ref["arrays"])):
        a, b = got["arrays"][k], ref["arrays"][k]
        if (
            a.shape != b.shape
            or a.dtype != b.dtype
            or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
        ):
            problems.append(f"array {k} differs")
    for section in ("figures", "files"):
        if set(got[section]) != set(ref[section]):
            problems.append(f"{section} differ: {sorted(set(got[section]) ^ set(ref[section]))}")
        for k in sorted(set(got[section]) & set(ref[section])):
            if _file_content(k, got[section][k]) != _file_content(k, ref[section][k]):
                problems.append(f"{section}/{k} differs")
    return problems


#: keys of a JSON result file that name the run rather than its result (the robot trajectory
#: document carries the job's id and when it was written)
FILE_VOLATILE = ("job_id",)


def _file_content(name: str, content: bytes | None):
    """A result file as compared: JSON parsed, without its timing fields and the job's id; else bytes."""
    if content is None or not name.endswith(".json"):
        return content

    def strip(obj):
        if isinstance(obj, dict):
            return {k: strip(v) for k, v in obj.items() if k not in FILE_VOLATILE}
        if isinstance(obj, list):
            return [strip(v) for v in obj]
        return obj

    return strip(normalise_summary(json.loads(content)))
