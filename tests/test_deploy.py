"""deploy/: the systemd units, the example configs and install.sh.

One staged installation (``deploy/install.sh --role lab`` and ``--role
router`` into a temporary root, a real virtual environment with wavedrive
installed from this checkout) is shared by the tests in this module:

- ``systemd-analyze verify`` on every unit inside that root (ExecStart paths
  resolve to the staged venv);
- each service's ExecStart command, taken from its unit file and run from the
  staged venv under a test-owned NOTIFY_SOCKET and the unit's WATCHDOG_USEC:
  READY=1, WATCHDOG=1 often enough for the unit's WatchdogSec, STOPPING=1 on
  SIGTERM and exit 0 within a few seconds;
- install.sh run again changes nothing, keeps an edited config, and a dry run
  touches nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import re
import shlex
import shutil
import signal
import socket
import subprocess
import sys
import time
import tomllib

import msgspec
import pytest

from wavedrive.common.runtime import config
from wavedrive.common.runtime.supervise import free_port
from wavedrive.common.tools.cli import COMMANDS

ROOT = pathlib.Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
UNITS = sorted(p.name for p in (DEPLOY / "systemd").glob("*.service"))
USER_UNITS = {"wavedrive-operator.service"}
EXAMPLES = sorted(p.name for p in (DEPLOY / "config").glob("*.toml"))
SYSTEMD_ANALYZE = shutil.which("systemd-analyze")
INSTALL = DEPLOY / "install.sh"
# The interpreter the staged venv is built from: this test run's, whose site-packages (a venv's,
# which install.sh's --system-site-packages shows the staged venv) already hold every dependency,
# so pip fetches nothing but the build backend.
PYTHON = sys.executable

# Sections of the example configs that belong to other parts of the system and
# may not be in the config tree yet, with the module that will define them.
#: the sections of the processes besides vehicle and operator (each decoded by the config tree)
PROCESS_SECTIONS = ("vesc", "netem", "dashboard")




# --- unit files ---------------------------------------------------------------------


def parse_unit(path: pathlib.Path) -> dict[str, list[tuple[str, str]]]:
    """Sections of a unit file -> [(key, value)] in order (keys repeat)."""
    sections: dict[str, list[tuple[str, str]]] = {}
    current = None
    for line in path.read_text().splitlines():
        line = line.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("[") and line.endswith("]"):
            current = sections.setdefault(line[1:-1], [])
            continue
        assert current is not None, f"{path.name}: key outside a section: {line}"
        assert not line.endswith("\\"), f"{path.name}: continuation lines are not used here"
        key, _, value = line.partition("=")
        current.append((key.strip(), value.strip()))
    return sections


def unit_values(path: pathlib.Path, section: str, key: str) -> list[str]:
    return [v for k, v in parse_unit(path).get(section, []) if k == key]


def unit_value(path: pathlib.Path, section: str, key: str) -> str | None:
    vals = unit_values(path, section, key)
    return vals[-1] if vals else None


def seconds(text: str) -> float:
    """A systemd time span as used in these units ("2s", "500ms", "1min")."""
    m = re.fullmatch(r"(\d+(?:\.\d+)?)(ms|s|min)?", text)
    assert m, f"unexpected time span {text!r}"
    return float(m.group(1)) * {"ms": 1e-3, "s": 1.0, None: 1.0, "min": 60.0}[m.group(2)]


def unit_environment(path: pathlib.Path) -> dict[str, str]:
    env = {}
    for v in unit_values(path, "Service", "Environment"):
        for item in shlex.split(v):
            k, _, val = item.partition("=")
            env[k] = val
    return env


def test_every_service_is_a_notify_service_with_a_watchdog_and_limits():
    for name in UNITS:
        p = DEPLOY / "systemd" / name
        u = parse_unit(p)
        assert unit_value(p, "Service", "ExecStart"), name
        if name == "wavedrive-vehicle-safe.service":
            assert unit_value(p, "Service", "Type") == "oneshot"
            assert "--safe-stop" in unit_value(p, "Service", "ExecStart")
            continue
        assert unit_value(p, "Service", "Type") == "notify", name
        assert unit_value(p, "Service", "NotifyAccess") == "main", name
        assert seconds(unit_value(p, "Service", "WatchdogSec")) > 0, name
        assert unit_value(p, "Service", "Restart") == "on-failure", name
        assert unit_value(p, "Unit", "StartLimitIntervalSec") and unit_value(p, "Unit", "StartLimitBurst"), name
        assert unit_value(p, "Service", "NoNewPrivileges") == "yes", name
        assert unit_value(p, "Service", "SystemCallFilter") == "@system-service", name
        assert "Install" in u, name
        cmd = shlex.split(unit_value(p, "Service", "ExecStart"))
        assert cmd[0] == "/opt/wavedrive/venv/bin/wavedrive", name
        conf = cmd[cmd.index("--config") + 1]
        if name in USER_UNITS:
            assert conf == "%E/wavedrive/operator.toml"
        else:
            assert conf.startswith("/etc/wavedrive/"), name
            assert unit_value(p, "Service", "ProtectSystem") == "strict", name
            assert unit_value(p, "Service", "PrivateTmp") == "yes", name
            assert unit_value(p, "Service", "ProtectHome") == "yes", name
            assert unit_value(p, "Service", "User") == "wavedrive" or unit_value(p, "Service", "DynamicUser") == "yes", name


def test_vehicle_unit_brakes_after_every_stop_and_on_failure():
    p = DEPLOY / "systemd" / "wavedrive-vehicle.service"
    assert unit_value(p, "Unit", "OnFailure") == "wavedrive-vehicle-safe.service"
    post = unit_value(p, "Service", "ExecStopPost")
    assert post.startswith("-") and post.endswith("--safe-stop")
    # Only the VESC's serial port classes and the camera, nothing else.
    assert unit_value(p, "Service", "DevicePolicy") == "closed"
    assert sorted(unit_values(p, "Service", "DeviceAllow")) == ["char-ttyACM rw", "char-ttyUSB rw", "char-video4linux rw"]
    assert unit_value(p, "Service", "SupplementaryGroups") == "dialout video"
    assert unit_value(p, "Service", "CPUSchedulingPolicy") == "fifo"
    assert int(unit_value(p, "Service", "CPUSchedulingPriority")) <= int(unit_value(p, "Service", "LimitRTPRIO"))


# --- the staged installation ----------------------------------------------------------


def run_install(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    p = subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True, timeout=300)
    if check:
        assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    return p


def manifest(root: pathlib.Path) -> dict[str, tuple[int, str]]:
    """path -> (mode, sha256) of every file under root (bytecode caches excluded)."""
    out = {}
    for p in sorted(root.rglob("*")):
        if "__pycache__" in p.parts or p.is_dir():
            continue
        rel = str(p.relative_to(root))
        if p.is_symlink():
            out[rel] = (0, "-> " + os.readlink(p))
        else:
            out[rel] = (p.stat().st_mode, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def checkout_marks() -> dict[str, int | None]:
    """What an in-tree build writes into the checkout (pip 21.3 and newer): build/ and the
    egg-info, each with its newest modification time (None: absent)."""
    out = {}
    for name in ("build", "wavedrive.egg-info"):
        p = ROOT / name
        out[name] = max((q.stat().st_mtime_ns for q in [p, *p.rglob("*")]), default=None) if p.exists() else None
    return out


#: checkout_marks() before and after the staged installs
_MARKS: dict[str, dict] = {}


@pytest.fixture(scope="module")
def staged(tmp_path_factory) -> pathlib.Path:
    """install.sh --role lab --user alice, then --role router, into one temporary root."""
    root = tmp_path_factory.mktemp("root")
    common = ["--prefix", str(root), "--python", PYTHON, "--system-site-packages"]
    _MARKS["before"] = checkout_marks()
    run_install("--role", "lab", "--user", "alice", *common)
    run_install("--role", "router", *common)
    _MARKS["after"] = checkout_marks()
    return root


def test_install_lays_out_units_configs_and_a_working_venv(staged):
    for u in UNITS:
        if u not in USER_UNITS:
            assert (staged / "etc/systemd/system" / u).read_bytes() == (DEPLOY / "systemd" / u).read_bytes()
    assert (staged / "etc/systemd/user/wavedrive-operator.service").is_file()
    for name, example in [("vehicle", "car-sim"), ("netem", "netem-paper"), ("dashboard", "dashboard-lab"), ("router", "router")]:
        assert (staged / f"etc/wavedrive/{name}.toml").read_bytes() == (DEPLOY / f"config/{example}.toml").read_bytes()
    assert (staged / "home/alice/.config/wavedrive/operator.toml").read_bytes() == (DEPLOY / "config/operator-lab.toml").read_bytes()
    for ex in EXAMPLES:
        assert (staged / "opt/wavedrive/share/config" / ex).is_file()
    # The venv holds a real (non-editable) install: it runs from the staged tree, not this checkout.
    wd = staged / "opt/wavedrive/venv/bin/wavedrive"
    p = subprocess.run([str(wd), "vehicle", "--help"], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0 and "--safe-stop" in p.stdout
    py = staged / "opt/wavedrive/venv/bin/python"
    where = subprocess.run([str(py), "-c", "import wavedrive.common.tools.cli as m; print(m.__file__)"], capture_output=True,
                           text=True, timeout=60, cwd="/")
    assert str(staged / "opt/wavedrive/venv") in where.stdout, where.stdout + where.stderr
    # The install built from a copy: nothing in the checkout was written (under sudo it would be root's).
    assert _MARKS["after"] == _MARKS["before"], _MARKS


def test_install_again_changes_nothing_and_keeps_edited_configs(staged):
    common = ["--prefix", str(staged), "--python", PYTHON, "--system-site-packages"]
    before = manifest(staged)
    p = run_install("--role", "lab", "--user", "alice", *common)
    assert "nothing changed" in p.stdout, p.stdout
    assert manifest(staged) == before
    # An operator edits the vehicle config; a re-install must keep it.
    cfg = staged / "etc/wavedrive/vehicle.toml"
    edited = cfg.read_text().replace('vehicle_id = "lab1"', 'vehicle_id = "lab7"')
    cfg.write_text(edited)
    p = run_install("--role", "lab", "--user", "alice", *common)
    assert cfg.read_text() == edited
    assert "kept (edited): /etc/wavedrive/vehicle.toml" in p.stdout
    assert "nothing changed" in p.stdout
    # A unit changed on disk is ours to replace (local changes belong in drop-ins).
    unit = staged / "etc/systemd/system/wavedrive-netem.service"
    unit.write_text(unit.read_text() + "\n# local edit\n")
    p = run_install("--role", "lab", "--user", "alice", *common)
    assert "updating:  /etc/systemd/system/wavedrive-netem.service" in p.stdout
    assert unit.read_bytes() == (DEPLOY / "systemd/wavedrive-netem.service").read_bytes()
    # A removed config comes back from the example.
    (staged / "etc/wavedrive/netem.toml").unlink()
    run_install("--role", "lab", "--user", "alice", *common)
    assert (staged / "etc/wavedrive/netem.toml").read_bytes() == (DEPLOY / "config/netem-paper.toml").read_bytes()
    cfg.write_text((DEPLOY / "config/car-sim.toml").read_text())  # leave the staged tree as installed
    # A dry run over the complete installation has nothing to do.
    before = manifest(staged)
    p = run_install("--role", "lab", "--user", "alice", "--dry-run", *common)
    assert "dry run: nothing to change" in p.stdout, p.stdout
    assert manifest(staged) == before


@pytest.mark.parametrize("role", ["vehicle", "operator", "router", "lab"])
def test_install_dry_run_touches_nothing(tmp_path, role):
    root = tmp_path / "root"
    p = run_install("--role", role, "--prefix", str(root), "--dry-run", "--python", PYTHON)
    assert not root.exists()
    assert "would run:" in p.stdout and "systemctl enable --now" in p.stdout
    expected_units = {"vehicle": ["wavedrive-vehicle.service", "wavedrive-vehicle-safe.service"],
                      "operator": ["wavedrive-dashboard.service"], "router": ["wavedrive-router.service"],
                      "lab": ["wavedrive-vehicle.service", "wavedrive-netem.service", "wavedrive-dashboard.service"]}[role]
    for u in expected_units:
        assert f"installing: /etc/systemd/system/{u}" in p.stdout
    assert ("/etc/systemd/user/wavedrive-operator.service" in p.stdout) == (role in ("operator", "lab"))


def test_install_rejects_bad_arguments(tmp_path):
    p = run_install("--role", "car", "--prefix", str(tmp_path), check=False)
    assert p.returncode == 2 and "--role 'car'" in p.stderr
    p = run_install("--prefix", str(tmp_path), check=False)
    assert p.returncode == 2 and "--role is required" in p.stderr
    p = run_install("--role", "lab", "--frobnicate", check=False)
    assert p.returncode == 2 and "--frobnicate" in p.stderr


# --- systemd-analyze verify -------------------------------------------------------------


@pytest.fixture(scope="module")
def verify_root(staged) -> pathlib.Path:
    """The staged root plus the distribution's own units (targets the wavedrive units
    reference: network-online.target, multi-user.target, ...)."""
    if SYSTEMD_ANALYZE is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    lib = staged / "usr/lib/systemd/system"
    if not lib.exists():
        shutil.copytree("/usr/lib/systemd/system", lib, symlinks=True)
    # venv/bin/python links to the host's interpreter by absolute path, which
    # systemd-analyze resolves inside the root: put that interpreter there too.
    for link in (staged / "opt/wavedrive/venv/bin").iterdir():
        if link.is_symlink():
            _mirror_host_path(staged, pathlib.Path(link.parent, os.readlink(link)))
    return staged


def _mirror_host_path(root: pathlib.Path, host: pathlib.Path) -> None:
    """Recreate host path ``host`` (following symlinks) under ``root``."""
    dest = root / host.relative_to("/")
    if dest.exists() or dest.is_symlink():
        return
    dest.parent.mkdir(parents=True, exist_ok=True)
    if host.is_symlink():
        target = os.readlink(host)
        os.symlink(target, dest)
        _mirror_host_path(root, pathlib.Path(os.path.normpath(host.parent / target)))
    else:
        shutil.copy2(host, dest)


@pytest.mark.parametrize("unit", UNITS)
def test_systemd_analyze_verify(verify_root, tmp_path, unit):
    env = dict(os.environ, SYSTEMD_LOG_COLOR="0", SYSTEMD_PAGER="")
    if unit in USER_UNITS:
        # systemd-analyze cannot verify user units inside a --root; verify the
        # installed file in user mode with its paths pointed into the staged root.
        text = (verify_root / "etc/systemd/user" / unit).read_text().replace("/opt/wavedrive/", f"{verify_root}/opt/wavedrive/")
        copy = tmp_path / unit
        copy.write_text(text)
        (tmp_path / "run").mkdir()
        env.update(XDG_RUNTIME_DIR=str(tmp_path / "run"), HOME=str(tmp_path))
        cmd = [SYSTEMD_ANALYZE, "--user", "verify", str(copy)]
    else:
        cmd = [SYSTEMD_ANALYZE, "verify", f"--root={verify_root}", f"/etc/systemd/system/{unit}"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=60, env=env)
    out = (p.stdout + p.stderr).strip()
    # Unknown keys and bad values are only warnings (exit 0): any output is a failure.
    assert p.returncode == 0 and out == "", out


# systemd-analyze security: 0 (fully confined) .. 10 (unconfined); "OK" is below 4.
# The vehicle needs devices, the network and real-time scheduling; the others less.
EXPOSURE_LIMITS = {"wavedrive-vehicle.service": 2.5, "wavedrive-vehicle-safe.service": 2.0}


@pytest.mark.parametrize("unit", [u for u in UNITS if u not in USER_UNITS])
def test_systemd_analyze_security_exposure(unit):
    if SYSTEMD_ANALYZE is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    p = subprocess.run([SYSTEMD_ANALYZE, "security", "--offline=yes", "--no-pager", str(DEPLOY / "systemd" / unit)],
                       capture_output=True, text=True, timeout=60, env=dict(os.environ, SYSTEMD_COLORS="0"))
    m = re.search(r"Overall exposure level for \S+: (\d+\.\d+)", p.stdout + p.stderr)
    assert m, p.stdout[-2000:] + p.stderr[-2000:]
    assert float(m.group(1)) <= EXPOSURE_LIMITS.get(unit, 2.0), p.stdout[-4000:]


def test_systemd_analyze_verify_catches_a_broken_unit(verify_root, tmp_path):
    """The check above can fail: a typo'd key and a missing binary are reported."""
    if SYSTEMD_ANALYZE is None:
        pytest.skip("systemd-analyze is not installed on this machine")
    bad = verify_root / "etc/systemd/system/wavedrive-broken.service"
    text = (DEPLOY / "systemd/wavedrive-router.service").read_text()
    bad.write_text(text.replace("WatchdogSec=", "WatchdogSecs=").replace("/bin/wavedrive router", "/bin/wavedrive-nope router"))
    try:
        p = subprocess.run([SYSTEMD_ANALYZE, "verify", f"--root={verify_root}", "/etc/systemd/system/wavedrive-broken.service"],
                           capture_output=True, text=True, timeout=60)
    finally:
        bad.unlink()
    out = p.stdout + p.stderr
    assert p.returncode != 0 and "WatchdogSecs" in out and "wavedrive-nope" in out, out


# --- example configs -----------------------------------------------------------------------


@pytest.mark.parametrize("name", EXAMPLES)
def test_example_config_validates(name):
    """The whole file decodes (every section belongs to the config tree; a typo would be an error)."""
    cfg = config.load(DEPLOY / "config" / name)
    assert cfg.vehicle_id
    # Every listen/connect endpoint is one the unit's RestrictAddressFamilies allows (IP or unix).
    for ep in [*cfg.network.listen, *cfg.network.connect]:
        assert ep.split("/")[0] in ("tcp", "udp", "tls", "quic", "unixsock-stream"), ep
    if cfg.network.tls.enabled:
        assert any(ep.startswith(("tls/", "quic/")) for ep in [*cfg.network.listen, *cfg.network.connect]), name


def _subset(want, got, where: str) -> None:
    """Every value the file sets is the decoded one (numbers compared as floats, tables key by key)."""
    if isinstance(want, dict):
        assert isinstance(got, dict), where
        for k, v in want.items():
            assert k in got, f"{where}.{k} not in the decoded section"
            _subset(v, got[k], f"{where}.{k}")
    elif isinstance(want, list):
        assert len(want) == len(got), where
        for i, (a, b) in enumerate(zip(want, got)):
            _subset(a, b, f"{where}[{i}]")
    elif isinstance(want, (int, float)) and not isinstance(want, bool):
        assert float(got) == pytest.approx(float(want)), where
    else:
        assert got == want, where


_SECTION_CASES = [(n, s) for n in EXAMPLES for s in PROCESS_SECTIONS if s in tomllib.loads((DEPLOY / "config" / n).read_text())]


@pytest.mark.parametrize(("name", "section"), _SECTION_CASES, ids=[f"{n}-{s}" for n, s in _SECTION_CASES])
def test_example_config_process_section_is_read(name, section):
    """The VESC, netem and dashboard sections of the examples reach their process: every value the
    file sets is the one the loaded config carries (not a default)."""
    raw = tomllib.loads((DEPLOY / "config" / name).read_text())[section]
    cfg = config.load(DEPLOY / "config" / name)
    _subset(raw, msgspec.to_builtins(getattr(cfg, section)), f"{name} [{section}]")


@pytest.mark.parametrize("name", EXAMPLES)
def test_broken_example_config_names_the_key(tmp_path, name):
    """Each example with one typo'd key and one wrong-typed value: the error
    names the file and the key."""
    text = (DEPLOY / "config" / name).read_text()
    typo = tmp_path / name
    typo.write_text(text.replace("[network]\n", "[network]\nmulticast_scoutng = false\n", 1))
    with pytest.raises(config.ConfigError) as e:
        config.load(typo)
    assert str(typo) in str(e.value) and "multicast_scoutng" in str(e.value)
    wrong = tmp_path / ("wrong-" + name)
    wrong.write_text(re.sub(r'^vehicle_id = ".*"$', 'vehicle_id = "car one"', text, flags=re.M)
                     if "vehicle_id" in text else text.replace("[network]\n", "[network]\nmode = \"mesh\"\n", 1))
    with pytest.raises(config.ConfigError) as e:
        config.load(wrong)
    assert str(wrong) in str(e.value)
    assert ("vehicle_id" in str(e.value)) if "vehicle_id" in text else ("network.mode" in str(e.value))


# --- the services, run as systemd would run them ---------------------------------------------


def _rewrite_endpoints(text: str, port: int) -> str:
    """Point every listen/connect endpoint of a config at 127.0.0.1:port (tcp)."""
    return re.sub(r'"(tcp|tls|udp|quic)/[^"]+:\d+"', f'"tcp/127.0.0.1:{port}"', text)


# service -> (config it runs with in the staged lab/router install, how to make it testable)
SERVICES = {
    "wavedrive-vehicle.service": "vehicle",
    "wavedrive-router.service": "router",
    "wavedrive-operator.service": "operator",
    "wavedrive-netem.service": "netem",
    "wavedrive-dashboard.service": "dashboard",
}


def service_command(staged: pathlib.Path, unit: str, key: str, tmp_path: pathlib.Path, port: int) -> list[str]:
    """The unit's command line with its paths resolved in the staged root, and
    the config copied with its endpoints moved to a free loopback port."""
    p = DEPLOY / "systemd" / unit
    line = unit_value(p, "Service", key)
    assert line, f"{unit}: no {key}="
    line = line.lstrip("-")
    cmd = shlex.split(line)
    cmd = [c.replace("/opt/wavedrive/", f"{staged}/opt/wavedrive/") for c in cmd]
    if "--config" in cmd:
        i = cmd.index("--config") + 1
        src = cmd[i].replace("%E/", f"{staged}/home/alice/.config/").replace("/etc/wavedrive/", f"{staged}/etc/wavedrive/")
        dst = tmp_path / pathlib.Path(src).name
        dst.write_text(_rewrite_endpoints(pathlib.Path(src).read_text(), port))
        cmd[i] = str(dst)
    return cmd


def service_env(unit: str, tmp_path: pathlib.Path, notify: str | None) -> dict[str, str]:
    p = DEPLOY / "systemd" / unit
    env = {k: v for k, v in os.environ.items() if k in ("PATH", "LANG", "LC_ALL", "TZ")}
    env.update(unit_environment(p))
    env["HOME"] = str(tmp_path)  # the unit's HOME (its state directory) is not writable here
    env.update(SDL_VIDEODRIVER="dummy", SDL_AUDIODRIVER="dummy")
    if notify:
        env["NOTIFY_SOCKET"] = notify
        wd = unit_value(p, "Service", "WatchdogSec")
        if wd:
            env["WATCHDOG_USEC"] = str(int(seconds(wd) * 1e6))
    return env


SANDBOX = pathlib.Path(__file__).with_name("unit_sandbox.py")


def sandboxed(unit: str, cmd: list[str]) -> list[str]:
    """``cmd`` under the unit's seccomp restrictions (tests/unit_sandbox.py)."""
    return [sys.executable, str(SANDBOX), str(DEPLOY / "systemd" / unit), "--", *cmd]


def _sandbox_unavailable() -> str | None:
    sys.path.insert(0, str(SANDBOX.parent))
    try:
        import unit_sandbox
    finally:
        sys.path.pop(0)
    return unit_sandbox.available()


@pytest.mark.parametrize("unit", list(SERVICES))
def test_service_notifies_and_stops_cleanly(staged, tmp_path, unit):
    """Under the unit's SystemCallFilter=, RestrictAddressFamilies=, MemoryDenyWriteExecute=
    and NoNewPrivileges= (as systemd applies them), so a hardening line that breaks numpy,
    OpenCV, casadi, rerun or Zenoh fails here. Where those restrictions cannot be applied
    (no seccomp here) the same checks run without them and say so: the sandboxed run is
    the stricter one, so running both would only repeat the plain one's checks."""
    command = SERVICES[unit]
    assert command in COMMANDS, f"`wavedrive {command}` is not registered in common/tools/cli.py"
    why = _sandbox_unavailable()
    if why:
        print(f"{unit}: without the unit's seccomp restrictions ({why})")
    wrap = (lambda c: c) if why else (lambda c: sandboxed(unit, c))
    port = free_port()
    wd_s = seconds(unit_value(DEPLOY / "systemd" / unit, "Service", "WatchdogSec"))
    for pre in unit_values(DEPLOY / "systemd" / unit, "Service", "ExecStartPre"):
        cmd = [c.replace("/opt/wavedrive/", f"{staged}/opt/wavedrive/") for c in shlex.split(pre.lstrip("-"))]
        r = subprocess.run(wrap(cmd), env=service_env(unit, tmp_path, None), capture_output=True, text=True, timeout=60)
        assert r.returncode == 0 or pre.startswith("-"), r.stderr
    sock_path = str(tmp_path / "notify")
    srv = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    srv.bind(sock_path)
    cmd = wrap(service_command(staged, unit, "ExecStart", tmp_path, port))
    proc = subprocess.Popen(cmd, env=service_env(unit, tmp_path, sock_path), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        srv.settimeout(60)  # imports on a loaded machine
        first = srv.recv(4096).decode()
        assert first.split("\n")[0] == "READY=1", first
        # Watchdog pings, as systemd would time them, for a few intervals.
        pings: list[float] = [time.monotonic()]
        srv.settimeout(wd_s)  # a longer silence is what makes systemd kill the service
        while len(pings) < 3:  # two intervals: the gap between pings is what systemd checks
            try:
                msg = srv.recv(4096).decode()
            except socket.timeout:
                pytest.fail(f"{unit}: no WATCHDOG=1 within WatchdogSec={wd_s}s after {len(pings) - 1} pings")
            if msg == "WATCHDOG=1":
                pings.append(time.monotonic())
        gaps = [b - a for a, b in zip(pings, pings[1:])]
        assert max(gaps) < wd_s, gaps
        t0 = time.monotonic()
        proc.send_signal(signal.SIGTERM)
        srv.settimeout(10)
        while True:
            msg = srv.recv(4096).decode()
            if msg.startswith("STOPPING=1"):
                break
        out, err = proc.communicate(timeout=10)
        elapsed = time.monotonic() - t0
        assert proc.returncode == 0, err[-3000:]
        assert elapsed < 5.0, elapsed
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
        srv.close()


@pytest.mark.parametrize("unit", ["wavedrive-vehicle.service", "wavedrive-router.service", "wavedrive-operator.service"])
def test_service_with_broken_config_fails_naming_the_key(staged, tmp_path, unit):
    cmd = service_command(staged, unit, "ExecStart", tmp_path, free_port())
    conf = pathlib.Path(cmd[cmd.index("--config") + 1])
    conf.write_text(conf.read_text().replace("[network]\n", "[network]\nlisten_on = []\n", 1))
    p = subprocess.run(cmd, env=service_env(unit, tmp_path, None), capture_output=True, text=True, timeout=60)
    assert p.returncode == 2, p.stderr
    assert str(conf) in p.stderr and "listen_on" in p.stderr, p.stderr


def test_vehicle_safe_stop_commands(staged, tmp_path):
    """ExecStopPost= of the vehicle and ExecStart= of its OnFailure unit: with
    the sim backend a no-op that says so, exit 0, no network needed."""
    for unit, key in [("wavedrive-vehicle.service", "ExecStopPost"), ("wavedrive-vehicle-safe.service", "ExecStart")]:
        cmd = service_command(staged, unit, key, tmp_path, free_port())
        t0 = time.monotonic()
        p = subprocess.run(cmd, env=service_env(unit, tmp_path, None), capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        assert "backend 'sim' drives no hardware" in p.stdout
        assert time.monotonic() - t0 < 20  # the safe unit's TimeoutStartSec
    # A backend that cannot be opened is a failure systemd records (exit 1), with the reason.
    cmd = service_command(staged, "wavedrive-vehicle-safe.service", "ExecStart", tmp_path, free_port())
    conf = pathlib.Path(cmd[cmd.index("--config") + 1])
    conf.write_text(conf.read_text().replace('backend = "sim"', 'backend = "vesc"'))
    p = subprocess.run(cmd, env=service_env("wavedrive-vehicle-safe.service", tmp_path, None), capture_output=True,
                       text=True, timeout=60)
    try:
        import wavedrive.vehicle.vesc  # noqa: F401  (the VESC branch: a real port is needed)
        have_vesc = True
    except ImportError:
        have_vesc = False
    if not have_vesc:
        assert p.returncode == 1 and "cannot open backend 'vesc'" in p.stderr, p.stderr


PROBE = """
import errno, mmap, os, socket
r = {}
try:
    socket.socket(socket.AF_PACKET, socket.SOCK_RAW); r["af_packet"] = "ok"
except OSError as e:
    r["af_packet"] = errno.errorcode[e.errno]
try:
    mmap.mmap(-1, 4096, prot=mmap.PROT_READ | mmap.PROT_WRITE | mmap.PROT_EXEC); r["wx"] = "ok"
except OSError as e:
    r["wx"] = errno.errorcode[e.errno]
try:
    os.chroot("/"); r["chroot"] = "ok"
except OSError as e:
    r["chroot"] = errno.errorcode[e.errno]
socket.socket(socket.AF_INET).close(); r["af_inet"] = "ok"
print(r)
"""


def test_sandbox_applies_the_units_restrictions():
    """The sandboxed service runs above mean something: under the vehicle
    unit's settings a raw packet socket, writable+executable memory and a
    call outside @system-service (chroot) are refused, while IP sockets work."""
    if why := _sandbox_unavailable():
        pytest.skip(f"cannot apply the unit's seccomp restrictions here: {why}")
    if os.geteuid() != 0:
        pytest.skip("the unrestricted baseline (AF_PACKET, chroot) needs root")
    plain = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=30)
    assert plain.stdout.strip() == str({"af_packet": "ok", "wx": "ok", "chroot": "ok", "af_inet": "ok"}), plain.stderr
    boxed = subprocess.run(sandboxed("wavedrive-vehicle.service", [sys.executable, "-c", PROBE]), capture_output=True,
                           text=True, timeout=30)
    assert boxed.stdout.strip() == str({"af_packet": "EAFNOSUPPORT", "wx": "EPERM", "chroot": "EPERM", "af_inet": "ok"}), boxed.stderr


def test_camera_process_encodes_h264_under_the_vehicle_units_restrictions(tmp_path):
    """The vehicle's unit runs its camera child too (seccomp and MemoryDenyWriteExecute= are
    inherited): PyAV's libx264 and OpenCV's renderer must work under them. The real camera
    process, its configuration on stdin as the vehicle passes it, no Zenoh peer needed."""
    if why := _sandbox_unavailable():
        pytest.skip(f"cannot apply the unit's seccomp restrictions here: {why}")
    summary = tmp_path / "camera.json"
    cfg = config.dumps(config.merge(config.Config(), {"camera": {"width": 320, "height": 240, "codec": "h264"}}))
    cmd = sandboxed("wavedrive-vehicle.service", [sys.executable, "-m", "wavedrive.common", "camera", "--config-stdin",
                                                  "--duration", "1.5", "--summary", str(summary)])
    env = dict(os.environ, HOME=str(tmp_path))
    env.pop("NOTIFY_SOCKET", None)
    p = subprocess.run(cmd, input=cfg, env=env, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads(summary.read_text())
    assert s["codec"] == "h264" and s["frames_sent"] >= 20 and s["frames_failed"] == 0, s
    assert s["nice"] >= 10  # below the control loop
