"""docker-compose.yml, Dockerfile and .env.example: the services, images and commands (parsed by
the programs' own argument parsers), ports, healthchecks and start order, volumes, and every
environment variable a container gets is one its program reads; no secret in the files. Where
the ``docker compose`` plugin is installed, ``docker compose config`` must pass."""

from __future__ import annotations

import re
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[2]
COMPOSE = ROOT / "docker-compose.yml"
SWABSIM_SERVICES = ("api", "dask-scheduler", "dask-worker", "viewer")
SERVICES = (*SWABSIM_SERVICES, "postgres")
#: the variables the postgres image reads (its documentation)
POSTGRES_IMAGE_VARS = {"POSTGRES_USER", "POSTGRES_PASSWORD", "POSTGRES_DB", "POSTGRES_INITDB_ARGS", "PGDATA"}
#: values that must come from .env, never from the file
SECRETS = {"POSTGRES_PASSWORD", "SWABSIM_API_TOKEN"}
INTERP = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)(?:(:?[-?])([^}]*))?\}")


@pytest.fixture(scope="module")
def compose() -> dict:
    return yaml.safe_load(COMPOSE.read_text())


def _interpolations() -> str:
    """The compose file without its comments (where ``${VAR}`` is only prose)."""
    return yaml.safe_dump(yaml.safe_load(COMPOSE.read_text()))


def _cmd(service: dict) -> list[str]:
    c = service["command"]
    return shlex.split(c) if isinstance(c, str) else [str(x) for x in c]


def _env(service: dict) -> dict[str, str]:
    e = service.get("environment") or {}
    if isinstance(e, list):
        e = dict(item.split("=", 1) for item in e)
    return {k: "" if v is None else str(v) for k, v in e.items()}


def _settings_env_names() -> set[str]:
    from swabsim.settings import Settings

    prefix = Settings.model_config.get("env_prefix", "")
    return {f"{prefix}{name}".upper() for name in Settings.model_fields}


def test_services_images_and_volumes(compose):
    services = compose["services"]
    assert set(services) == set(SERVICES)
    for name in SWABSIM_SERVICES:  # one image built from the one Dockerfile
        s = services[name]
        assert s["build"] in (".", {"context": "."}), name
        assert s["image"] == "swabsim:latest", name
    assert services["postgres"]["image"].startswith("postgres:")
    assert "build" not in services["postgres"]
    # named volumes: PostgreSQL's data, and one data folder shared by the API and the workers
    assert set(compose["volumes"]) == {"swabsim-data", "swabsim-pgdata"}
    assert "swabsim-pgdata:/var/lib/postgresql/data" in services["postgres"]["volumes"]
    data_dir = {}
    for name in ("api", "dask-worker"):
        mounts = [v for v in services[name]["volumes"] if v.startswith("swabsim-data:")]
        assert len(mounts) == 1, name
        data_dir[name] = mounts[0].split(":")[1]
        assert _env(services[name])["SWABSIM_DATA_DIR"] == data_dir[name]
    assert data_dir["api"] == data_dir["dask-worker"] == "/data"


def test_commands_parse_with_the_programs_own_parsers(compose):
    from distributed.cli import dask_scheduler, dask_worker
    from swabsim.cli import build_parser

    services = compose["services"]
    api = _cmd(services["api"])
    assert api[0] == "swabsim"
    args = build_parser().parse_args(api[1:])
    assert args.command == "serve" and args.host == "0.0.0.0" and args.port == 8000 and args.no_viewer

    sched = _cmd(services["dask-scheduler"])
    assert sched[:2] == ["dask", "scheduler"]
    ctx = dask_scheduler.main.make_context("dask scheduler", sched[2:])
    assert str(ctx.params["port"]) == "8786" and ctx.params["host"] == "0.0.0.0"

    worker = _cmd(services["dask-worker"])
    assert worker[:2] == ["dask", "worker"]
    ctx = dask_worker.main.make_context("dask worker", worker[2:])
    assert ctx.params["scheduler"] == "tcp://dask-scheduler:8786"
    assert ctx.params["nthreads"] == 1 and ctx.params["n_workers"] == "1"
    assert ctx.params["name"] is None  # replicas need distinct names: let Dask choose
    assert _env(services["api"])["SWABSIM_DASK_SCHEDULER"] == ctx.params["scheduler"]

    viewer = _cmd(services["viewer"])
    assert viewer[:3] == ["python", "-m", "swabsim_viewer"]
    flags = dict(zip(viewer[3::2], viewer[4::2]))
    assert flags["--api"] == "http://api:8000" and flags["--port"] == "8080" and flags["--host"] == "0.0.0.0"


def test_viewer_accepts_its_command_line(compose):
    """The viewer (another package of this repository) takes the flags the compose file gives it."""
    out = subprocess.run(
        [sys.executable, "-m", "swabsim_viewer", "--help"], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr[-2000:]
    viewer = _cmd(compose["services"]["viewer"])
    for flag in viewer[3::2]:
        assert flag in out.stdout, flag


def test_ports(compose):
    services = compose["services"]

    def published(name):
        return [str(p).rsplit(":", 2)[-2:] for p in services[name].get("ports", [])]

    assert published("api") == [["8000", "8000"]]
    assert published("viewer") == [["8080", "8080"]]
    for name in ("dask-worker", "dask-scheduler", "postgres"):  # internal only; workers scale
        assert not services[name].get("ports"), name
    # published on loopback unless the operator says otherwise
    for name in ("api", "viewer"):
        assert all(str(p).startswith("${PUBLISH_ADDRESS:-127.0.0.1}:") for p in services[name]["ports"])


def test_healthchecks_and_start_order(compose):
    services = compose["services"]
    for name, s in services.items():
        hc = s.get("healthcheck")
        assert hc and hc.get("test"), f"{name} has no healthcheck"
        test = hc["test"]
        assert test[0] in ("CMD", "CMD-SHELL"), name
        if test[:3] == ["CMD", "python", "-c"]:
            compile(test[3], f"<healthcheck of {name}>", "exec")  # the probe is valid Python
    # the probes ask endpoints that exist
    from swabsim.service.api.routes import system

    assert "/health" in {r.path for r in system.router.routes}
    assert "/health" in services["api"]["healthcheck"]["test"][-1]
    sched_dash = _cmd(services["dask-scheduler"])[
        _cmd(services["dask-scheduler"]).index("--dashboard-address") + 1
    ]
    assert sched_dash.rsplit(":", 1)[1] in services["dask-scheduler"]["healthcheck"]["test"][-1]
    wk = _cmd(services["dask-worker"])
    assert (
        wk[wk.index("--dashboard-address") + 1].rsplit(":", 1)[1]
        in services["dask-worker"]["healthcheck"]["test"][-1]
    )
    assert "pg_isready" in " ".join(services["postgres"]["healthcheck"]["test"])

    expected = {
        "api": {"postgres", "dask-scheduler"},
        "dask-worker": {"dask-scheduler", "postgres"},
        "viewer": {"api"},
        "dask-scheduler": set(),
        "postgres": set(),
    }
    for name, deps in expected.items():
        got = services[name].get("depends_on") or {}
        assert set(got) == deps, name
        for dep, cond in got.items():
            assert cond == {"condition": "service_healthy"}, (name, dep)


def test_environment_is_only_what_the_programs_read(compose):
    known = _settings_env_names()
    services = compose["services"]
    for name in SWABSIM_SERVICES:
        for var in _env(services[name]):
            if var.startswith("DASK_"):  # Dask's own configuration: must name a real key
                import dask

                key = var[len("DASK_") :].lower().replace("__", ".").replace("_", "-")
                assert dask.config.get(key, default=None) is not None, (name, var)
                continue
            assert var in known, f"{name}: {var} is not read by swabsim.settings.Settings"
    for var in _env(services["postgres"]):
        assert var in POSTGRES_IMAGE_VARS, var
    # what each program needs is there
    api = _env(services["api"])
    assert {"SWABSIM_DATA_DIR", "SWABSIM_DATABASE_URL", "SWABSIM_DASK_SCHEDULER", "SWABSIM_API_TOKEN"} <= set(
        api
    )
    assert api["SWABSIM_DATABASE_URL"].startswith("postgresql://swabsim:")
    assert api["SWABSIM_DATABASE_URL"].endswith("@postgres:5432/swabsim")
    viewer = _env(services["viewer"])
    assert viewer["SWABSIM_API_URL"] == "http://api:8000" and "SWABSIM_API_TOKEN" in viewer


def test_no_secrets_and_safe_defaults():
    from swabsim.settings import Settings

    text = COMPOSE.read_text()
    doc = yaml.safe_load(text)
    found = {}
    for m in INTERP.finditer(_interpolations()):
        found.setdefault(m.group(1), set()).add((m.group(2) or "", m.group(3) or ""))
    # the secrets are required variables, never values in the file
    for var in SECRETS:
        assert found.get(var) and all(op == ":?" for op, _ in found[var]), var
    for name, s in doc["services"].items():
        for var, value in _env(s).items():
            if var in SECRETS:
                assert INTERP.fullmatch(value.strip()), (name, var)
    pw = _env(doc["services"]["postgres"])["POSTGRES_PASSWORD"]
    url = _env(doc["services"]["api"])["SWABSIM_DATABASE_URL"]
    assert pw in url  # the URL's password is the same interpolation
    # every other interpolation has a default, equal to the application's own default
    for var, uses in found.items():
        if var in SECRETS:
            continue
        for op, default in uses:
            assert op == ":-", (var, op)
            if var.startswith("SWABSIM_"):
                field = Settings.model_fields[var[len("SWABSIM_") :].lower()]
                assert default == str(field.default), (var, default, field.default)
    # nothing that looks like a literal secret anywhere: secret-named variables and the passwords
    # inside URLs are all interpolations
    for name, s in doc["services"].items():
        for var, value in _env(s).items():
            if re.search(r"(?i)password|token|secret", var):
                assert INTERP.fullmatch(value.strip()), (name, var)
    for m in re.finditer(r"://[^:/\s]+:([^@\s]+)@", text):
        assert m.group(1).startswith("${"), m.group(0)


def test_env_example_lists_every_variable_without_values():
    example = (ROOT / ".env.example").read_text()
    assigned = dict(re.findall(r"(?m)^#?\s*([A-Z][A-Z0-9_]*)=(.*)$", example))
    used = {m.group(1) for m in INTERP.finditer(_interpolations())}
    assert used <= set(assigned), used - set(assigned)
    for var in SECRETS:  # required, and empty: a copy of the example must be filled in
        assert re.search(rf"(?m)^{var}=$", example), var


def test_dockerfile_installs_the_readme_pins():
    docker = (ROOT / "Dockerfile").read_text()
    assert re.search(r"(?m)^FROM python:3\.11-slim$", docker)
    assert "pip install -r requirements.lock" in docker
    assert "pip install --no-deps -e ." in docker
    for script in ("start.sh", "test.sh"):  # the README's set-up scripts install the same lock
        text = (ROOT / "scripts" / script).read_text()
        assert "-r requirements.lock" in text and "--no-deps -e ." in text, script
    assert (
        "requirements.lock" in (ROOT / "README.md").read_text()
        or "scripts/start.sh" in (ROOT / "README.md").read_text()
    )
    assert re.search(r"(?m)^USER \w+", docker), "the services must not run as root"
    ignore = (ROOT / ".dockerignore").read_text().split()
    for entry in (".git", ".venv", ".env"):
        assert entry in ignore
    for needed in ("requirements.lock", "pyproject.toml", "README.md", "backend", "frontend", "meshes"):
        assert needed not in ignore


def _compose_cli() -> tuple[list[str], int] | None:
    """The compose command and its major version: the docker plugin (v2), else a standalone
    ``docker-compose`` (v2, or Debian's v1)."""
    if shutil.which("docker"):
        r = subprocess.run(["docker", "compose", "version", "--short"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker", "compose"], int(r.stdout.strip().lstrip("v").split(".")[0] or 2)
    if shutil.which("docker-compose"):
        r = subprocess.run(["docker-compose", "version", "--short"], capture_output=True, text=True)
        if r.returncode == 0:
            return ["docker-compose"], int(r.stdout.strip().lstrip("v").split(".")[0])
    return None


def test_docker_compose_config(tmp_path):
    found = _compose_cli()
    if found is None:
        pytest.skip(
            "no docker compose here (`docker compose version` fails: the plugin is not installed, and there "
            "is no docker-compose); the file is checked by the other tests of this module"
        )
    cli, major = found
    path = COMPOSE
    if major < 2:  # compose v1 predates the top-level `name:`; check the rest of the file with it
        path = tmp_path / "docker-compose.yml"
        path.write_text(re.sub(r"(?m)^name: .*\n", "", COMPOSE.read_text()))
    env = {
        "PATH": "/usr/bin:/bin:/usr/local/bin",
        "HOME": str(tmp_path),
        "POSTGRES_PASSWORD": "test-password-for-config",
        "SWABSIM_API_TOKEN": "test-token-0123456789abcdef",
    }
    r = subprocess.run(
        [*cli, "-f", str(path), "config"], env=env, capture_output=True, text=True, cwd=tmp_path
    )
    assert r.returncode == 0, r.stderr
    resolved = yaml.safe_load(r.stdout)
    assert set(resolved["services"]) == set(SERVICES)
    api_env = resolved["services"]["api"]["environment"]
    assert (
        api_env["SWABSIM_DATABASE_URL"]
        == "postgresql://swabsim:test-password-for-config@postgres:5432/swabsim"
    )
    assert api_env["SWABSIM_LOG_LEVEL"] == "INFO" and str(api_env["SWABSIM_MAX_UPLOAD_BYTES"]) == "67108864"
    # without a required variable it refuses, naming it
    for var in SECRETS:
        r = subprocess.run(
            [*cli, "-f", str(path), "config"],
            env={k: v for k, v in env.items() if k != var},
            capture_output=True,
            text=True,
            cwd=tmp_path,
        )
        assert r.returncode != 0 and var in r.stderr, (var, r.stderr)
