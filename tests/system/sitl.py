"""Real SITL autopilots for the tests: find them, give each a collision-free instance, run each
in its own working directory, watch it over a second link, and stop every process at the end.

Discovery: `ARDUPILOT_SITL` (the `arducopter` binary; defaults `ARDUPILOT_DEFAULTS`, else a
`copter.parm` beside it) and `PX4_SITL` (the `px4` binary, its ROMFS in `../etc`), else the
shared builds at `../shared/sitl/` relative to the project root. None found = tests skip.

Instances. ArduPilot's SITL stores `-I<n>` in a uint8_t, so n must be 0–255 (a larger n wraps
and the vehicle listens somewhere else), and shifts every port it binds by 10·n: TCP 5760 +
10n (SERIAL0), 5762 + 10n (SERIAL1), 5763 + 10n (SERIAL2), UDP 5501 + 10n (RC input). PX4's
`-i <n>` (MAV_SYS_ID n + 1, so n ≤ 253) binds UDP 14580 + n (onboard link), 18570 + n (GCS
link), 14280 + n, 13030 + n and 19450 + n. Its onboard link sends to 14540 + n only for n ≤ 9
(all larger instances share 14549), but answers whoever talks to it: the tests connect with
`udpout:127.0.0.1:<14580 + n>`, which works for every instance. An instance is taken only
while its lock file (flock, in the temp directory: shared by every pytest worker and every
concurrent run on the machine) is held and all its ports are free; the scan starts at an offset
drawn from a kernel-assigned free port, so concurrent runs rarely even contend.

Processes: own session (killed as a group), PR_SET_PDEATHSIG (killed if pytest dies), own
temporary working directory, stopped with SIGTERM then SIGKILL, and `stop()` is idempotent.

Watching: a second MAVLink link per instance (ArduPilot SERIAL1, PX4's GCS link) read by a
thread: every HEARTBEAT mode change with its wall time, the position, readiness. It sends
nothing periodic with system id 255, so it never feeds ArduPilot's GCS failsafe.
"""

from __future__ import annotations

import contextlib
import ctypes
import fcntl
import math
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarmform.vehicles.mavlink.flavours import ArduCopterFlavour, Flavour, Px4Flavour, Telemetry
from swarmform.vehicles.mavlink.frames import EARTH_RADIUS_M
from swarmform.vehicles.mavlink.link import open_connection, parse_url

ROOT = Path(__file__).resolve().parents[2]
SHARED = ROOT.parent / "shared" / "sitl"
LOCK_DIR = Path(tempfile.gettempdir()) / "swarmform-sitl-locks"
ARDUPILOT_MAX_INSTANCE = 255
PX4_MAX_INSTANCE = 200
HOME = (-35.363261, 149.165230, 584.0)
"""ArduPilot's CMAC field; the start scripts use it too."""
PX4_HOME = (47.397742, 8.545594, 488.0)
PX4_SITL_PARAMS: dict[str, str] = {"MPC_XY_VEL_I_ACC": "1.0"}
"""Set on every PX4 instance through PX4's own SITL override (rcS: `PX4_PARAM_<name>`), unless
the environment sets it. The SIH quadrotor's linear drag (SIH_KDV 1 N/(m/s) on SIH_MASS 1 kg:
1 m/s² at 1 m/s) is cancelled only by the velocity loop's integrator, which PX4's stock 0.4
builds over many seconds; 1.0 (PX4's range 0–60, the gain meant for steady disturbances) does it
in a few. Same value in `agents/sitl/start_px4_sitl.sh`; numbers in `agents/sitl/README.md`."""
WATCH_SYSID = 254


# ----------------------------------------------------------------------------- discovery
@dataclass(frozen=True)
class ArduPilotBinary:
    binary: Path
    defaults: Path | None


@dataclass(frozen=True)
class Px4Binary:
    binary: Path
    etc: Path


def _executable(path: Path) -> bool:
    return path.is_file() and os.access(path, os.X_OK)


def find_ardupilot() -> ArduPilotBinary | None:
    env = os.environ.get("ARDUPILOT_SITL")
    binary = Path(env) if env else SHARED / "arducopter"
    if not _executable(binary):
        return None
    env_defaults = os.environ.get("ARDUPILOT_DEFAULTS")
    defaults = Path(env_defaults) if env_defaults else binary.parent / "copter.parm"
    return ArduPilotBinary(binary.resolve(), defaults.resolve() if defaults.is_file() else None)


def find_px4() -> Px4Binary | None:
    env = os.environ.get("PX4_SITL")
    binary = Path(env) if env else SHARED / "px4" / "bin" / "px4"
    etc = binary.parent.parent / "etc"
    if not _executable(binary) or not (etc / "init.d-posix" / "rcS").is_file():
        return None
    return Px4Binary(binary.absolute(), etc.absolute())


# ----------------------------------------------------------------------------- instances
def ardupilot_ports(instance: int) -> tuple[list[int], list[int]]:
    """(TCP, UDP) ports ArduPilot SITL `-I instance` binds (its own rule: base + 10·n)."""
    if not 0 <= instance <= ARDUPILOT_MAX_INSTANCE:
        raise ValueError(f"ArduPilot instance {instance} outside 0..255 (stored in a uint8_t)")
    shift = 10 * instance
    return [5760 + shift, 5762 + shift, 5763 + shift], [5501 + shift]


def px4_ports(instance: int) -> tuple[list[int], list[int]]:
    """(TCP, UDP) ports PX4 SITL `-i instance` (SIH) binds (its px4-rc.mavlink rule)."""
    if not 0 <= instance <= PX4_MAX_INSTANCE:
        raise ValueError(f"PX4 instance {instance} outside 0..{PX4_MAX_INSTANCE}")
    n = instance
    return [], [14580 + n, 18570 + n, 14280 + n, 13030 + n, 19450 + n]


def ports_free(tcp: list[int], udp: list[int]) -> bool:
    """Whether nobody listens on these ports (on any address) right now."""
    for port, kind in [(p, socket.SOCK_STREAM) for p in tcp] + [
        (p, socket.SOCK_DGRAM) for p in udp
    ]:
        with socket.socket(socket.AF_INET, kind) as sock:
            if kind == socket.SOCK_STREAM:
                # a TIME_WAIT remnant does not stop the autopilot (it sets SO_REUSEADDR either)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                sock.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True


def _kernel_free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        port: int = sock.getsockname()[1]
        return port


class Reservation:
    """Instance numbers held (by flock) until `release()`."""

    def __init__(self, kind: str, instances: list[int], files: list[TextIO]) -> None:
        self.kind = kind
        self.instances = instances
        self._files = files

    def release(self) -> None:
        for handle in self._files:
            with contextlib.suppress(OSError):
                fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
        self._files = []


def reserve(
    kind: str,
    count: int,
    max_instance: int,
    ports_of: Callable[[int], tuple[list[int], list[int]]],
    start: int | None = None,
) -> Reservation:
    """`count` instances of `kind` (not necessarily consecutive) whose lock and ports are free."""
    LOCK_DIR.mkdir(parents=True, exist_ok=True)
    span = max_instance + 1
    offset = _kernel_free_port() % span if start is None else start
    held: list[int] = []
    files: list[TextIO] = []
    for k in range(span):
        if len(held) == count:
            break
        instance = (offset + k) % span
        handle = (LOCK_DIR / f"{kind}-{instance}.lock").open("a")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            handle.close()
            continue
        if ports_free(*ports_of(instance)):
            held.append(instance)
            files.append(handle)
        else:
            fcntl.flock(handle, fcntl.LOCK_UN)
            handle.close()
    if len(held) < count:
        Reservation(kind, held, files).release()
        raise RuntimeError(f"no {count} free {kind} SITL instances (found {held})")
    return Reservation(kind, held, files)


# ----------------------------------------------------------------------------- processes
def _die_with_parent() -> None:
    """In the child between fork and exec: SIGKILL when the test process dies."""
    with contextlib.suppress(OSError):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG


class SitlProcess:
    """One autopilot process in its own session and working directory."""

    def __init__(self, name: str, argv: list[str], workdir: Path, env: dict[str, str]) -> None:
        self.name = name
        self.workdir = workdir
        self.log_path = workdir / f"{name}.log"
        self._log = self.log_path.open("wb")
        self.started_s = time.monotonic()
        self.process = subprocess.Popen(
            argv,
            cwd=workdir,
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=subprocess.STDOUT,
            start_new_session=True,
            preexec_fn=_die_with_parent,
        )

    def cpu_s(self) -> float:
        """User + system CPU seconds the process has used so far."""
        fields = Path(f"/proc/{self.process.pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self) -> None:
        if self.process.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.killpg(self.process.pid, signal.SIGTERM)
            try:
                self.process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(self.process.pid, signal.SIGKILL)
                self.process.wait(timeout=5.0)
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.process.pid, signal.SIGKILL)  # anything it left in its group
        self._log.close()

    def log_tail(self, chars: int = 2000) -> str:
        try:
            return self.log_path.read_text(errors="replace")[-chars:]
        except OSError:
            return ""


def offset_of(
    home: tuple[float, float, float], east_m: float, north_m: float = 0.0
) -> tuple[float, float, float]:
    """The point `east_m` east and `north_m` north of `home` (equirectangular, ArduPilot's
    Earth radius, the inverse of the adapter's `frames.origin_offset_from_fix`)."""
    lat, lon, alt = home
    return (
        lat + math.degrees(north_m / EARTH_RADIUS_M),
        lon + math.degrees(east_m / (EARTH_RADIUS_M * math.cos(math.radians(lat)))),
        alt,
    )


@dataclass
class Instance:
    """A running autopilot: its URLs and its process."""

    autopilot: str
    number: int
    sysid: int
    agent_url: str
    watch_url: str
    process: SitlProcess
    home: tuple[float, float, float]


def start_ardupilot(
    found: ArduPilotBinary,
    instance: int,
    workdir: Path,
    home: tuple[float, float, float],
    speedup: float,
    extra_params: dict[str, float] | None = None,
) -> Instance:
    """`arducopter -I<n> --model + --home … --sysid n+1 --serial0 tcp:0 --speedup S`."""
    workdir.mkdir(parents=True, exist_ok=True)
    defaults = [str(found.defaults)] if found.defaults is not None else []
    if extra_params:
        extra = workdir / "extra.parm"
        extra.write_text("".join(f"{k} {v:g}\n" for k, v in extra_params.items()))
        defaults.append(str(extra))
    sysid = instance % 250 + 1
    argv = [
        str(found.binary),
        f"-I{instance}",
        "--model",
        "+",
        "--home",
        f"{home[0]:.7f},{home[1]:.7f},{home[2]:g},0",
        "--sysid",
        str(sysid),
        "--serial0",
        "tcp:0",
        "--speedup",
        f"{speedup:g}",
    ]
    if defaults:
        argv += ["--defaults", ",".join(defaults)]
    process = SitlProcess(f"arducopter{instance}", argv, workdir, dict(os.environ))
    tcp, _ = ardupilot_ports(instance)
    return Instance(
        "ardupilot",
        instance,
        sysid,
        f"tcp:127.0.0.1:{tcp[0]}",
        f"tcp:127.0.0.1:{tcp[1]}",
        process,
        home,
    )


def px4_bin_dir(found: Px4Binary, scratch: Path) -> Path:
    """A bin directory whose `px4-<module>` entries are links to `px4` (rcS calls them).

    The shared build's `bin/` must hold them as symbolic links; if a copy turned them into
    plain files (they then contain just "px4" and are not executable), a private directory of
    links to the same binary is made in `scratch`.
    """
    bin_dir = found.binary.parent
    if _executable(bin_dir / "px4-param"):
        return bin_dir
    private = scratch / "px4-bin"
    if not (private / "px4").exists():
        private.mkdir(parents=True, exist_ok=True)
        os.symlink(found.binary, private / "px4")
        for entry in bin_dir.iterdir():
            if not entry.name.startswith("px4-"):
                continue
            if entry.name.endswith(".sh"):
                shutil.copy(entry, private / entry.name)
            else:
                os.symlink("px4", private / entry.name)
    return private


def start_px4(
    found: Px4Binary,
    instance: int,
    workdir: Path,
    home: tuple[float, float, float],
    bin_dir: Path,
) -> Instance:
    """`px4 -i <n> -d -s etc/init.d-posix/rcS -w <workdir> <etc>` with the SIH quadrotor."""
    workdir.mkdir(parents=True, exist_ok=True)
    env = {
        **os.environ,
        "PX4_SIM_MODEL": os.environ.get("PX4_SIM_MODEL", "sihsim_quadx"),
        "PX4_HOME_LAT": f"{home[0]:.7f}",
        "PX4_HOME_LON": f"{home[1]:.7f}",
        "PX4_HOME_ALT": f"{home[2]:g}",
        **{
            f"PX4_PARAM_{name}": os.environ.get(f"PX4_PARAM_{name}", value)
            for name, value in PX4_SITL_PARAMS.items()
        },
    }
    argv = [
        str(bin_dir / "px4"),
        "-i",
        str(instance),
        "-d",
        "-s",
        "etc/init.d-posix/rcS",
        "-w",
        str(workdir),
        str(found.etc),
    ]
    process = SitlProcess(f"px4_{instance}", argv, workdir, env)
    return Instance(
        "px4",
        instance,
        instance + 1,
        f"udpout:127.0.0.1:{14580 + instance}",
        f"udpout:127.0.0.1:{18570 + instance}",
        process,
        home,
    )


# ----------------------------------------------------------------------------- watching
@dataclass
class Sample:
    t_s: float
    mode: str
    armed: bool
    north_m: float
    east_m: float
    down_m: float


@dataclass
class Watch:
    """The second link: a thread records every mode change and the latest state."""

    instance: Instance
    flavour: Flavour = field(init=False)
    telemetry: Telemetry = field(default_factory=Telemetry)
    modes: list[tuple[float, str, bool]] = field(default_factory=list)
    track: list[Sample] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    params: dict[str, float] = field(default_factory=dict)
    position: tuple[float, float, float] | None = None
    landed_state: int | None = None
    _conn: Any = None
    _stop: threading.Event = field(default_factory=threading.Event)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _thread: threading.Thread | None = None

    def __post_init__(self) -> None:
        self.flavour = (
            ArduCopterFlavour() if self.instance.autopilot == "ardupilot" else Px4Flavour()
        )

    def start(self, timeout_s: float = 20.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self._conn = open_connection(
                    parse_url(self.instance.watch_url),
                    source_system=WATCH_SYSID,
                    source_component=mavlink2.MAV_COMP_ID_MISSIONPLANNER,
                )
                break
            except OSError:
                if time.monotonic() > deadline or not self.instance.process.alive():
                    raise
                time.sleep(0.2)
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _send(self, fn: Callable[[Any], None]) -> None:
        with self._lock:
            fn(self._conn.mav)

    def _request_streams(self) -> None:
        for msg_id, rate_hz in ((0, 5.0), (1, 2.0), (24, 2.0), (32, 10.0), (193, 2.0), (245, 2.0)):
            self.command(mavlink2.MAV_CMD_SET_MESSAGE_INTERVAL, float(msg_id), 1e6 / rate_hz)

    def _run(self) -> None:
        next_hello_s = 0.0
        while not self._stop.is_set():
            now_s = time.monotonic()
            if now_s >= next_hello_s:
                # PX4's GCS link answers whoever talks to it; ArduPilot streams only on request
                next_hello_s = now_s + 2.0
                self._send(lambda mav: mav.heartbeat_send(6, 8, 0, 0, 4))
                if self.instance.autopilot == "ardupilot":
                    self._request_streams()
            try:
                msg = self._conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                time.sleep(0.1)
                continue
            if msg is None or msg.get_srcSystem() != self.instance.sysid:
                continue
            self._on(msg, time.monotonic())

    def _on(self, msg: Any, now_s: float) -> None:
        kind, t = msg.get_type(), self.telemetry
        if kind == "HEARTBEAT" and msg.get_srcComponent() == 1:
            mode = self.flavour.mode_name(int(msg.custom_mode))
            armed = bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED)
            t.custom_mode, t.armed = int(msg.custom_mode), armed
            if not self.modes or self.modes[-1][1:] != (mode, armed):
                self.modes.append((now_s, mode, armed))
        elif kind == "SYS_STATUS":
            t.sensors_present = int(msg.onboard_control_sensors_present)
            t.sensors_enabled = int(msg.onboard_control_sensors_enabled)
            t.sensors_health = int(msg.onboard_control_sensors_health)
        elif kind == "EKF_STATUS_REPORT":
            t.ekf_flags = int(msg.flags)
        elif kind == "GPS_RAW_INT":
            t.gps_fix_type = int(msg.fix_type)
        elif kind == "LOCAL_POSITION_NED":
            t.have_local_position = True
            self.position = (float(msg.x), float(msg.y), float(msg.z))
            mode = self.modes[-1][1] if self.modes else "?"
            self.track.append(Sample(now_s, mode, t.armed, *self.position))
        elif kind == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif kind == "STATUSTEXT":
            self.texts.append((now_s, str(msg.text)))
        elif kind == "PARAM_VALUE":
            self.params[str(msg.param_id)] = float(msg.param_value)

    def command(self, command: int, *params: float) -> None:
        p = [*params, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0][:7]
        self._send(lambda mav: mav.command_long_send(self.instance.sysid, 1, command, 0, *p))

    def set_param(self, name: str, value: float, timeout_s: float = 5.0) -> None:
        """PARAM_SET, repeated until the autopilot echoes the value."""
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send(
                lambda mav: mav.param_set_send(
                    self.instance.sysid,
                    1,
                    name.encode(),
                    float(value),
                    mavlink2.MAV_PARAM_TYPE_REAL32,
                )
            )
            if wait_until(lambda: abs(self.params.get(name, math.nan) - value) < 1e-6, 1.0):
                return
        raise AssertionError(f"{self.instance.autopilot}{self.instance.number}: {name} not set")

    def get_param(self, name: str, timeout_s: float = 5.0) -> float:
        """PARAM_REQUEST_READ, repeated until the autopilot answers."""
        self.params.pop(name, None)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._send(
                lambda mav: mav.param_request_read_send(self.instance.sysid, 1, name.encode(), -1)
            )
            if wait_until(lambda: name in self.params, 1.0):
                return self.params[name]
        raise AssertionError(f"{self.instance.autopilot}{self.instance.number}: no {name}")

    def set_mode(self, custom_mode: int) -> None:
        """DO_SET_MODE as another ground station would (ArduPilot: custom mode number)."""
        self.command(mavlink2.MAV_CMD_DO_SET_MODE, 1.0, float(custom_mode))

    def ready(self) -> bool:
        return self.flavour.readiness(self.telemetry, require_gps=True) is None

    def disarmed_on_ground(self) -> bool:
        on_ground = self.landed_state in (None, mavlink2.MAV_LANDED_STATE_ON_GROUND)
        down = self.position[2] if self.position is not None else 0.0
        return bool(self.modes) and not self.telemetry.armed and on_ground and abs(down) < 1.0

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._conn is not None:
            self._conn.close()


def processes_in(workdir: Path) -> list[int]:
    """PIDs whose working directory or command line is inside `workdir` (leftovers)."""
    found = []
    prefix = str(workdir)
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or int(entry.name) == os.getpid():
            continue
        try:
            cwd = os.readlink(entry / "cwd")
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if cwd.startswith(prefix) or prefix in cmdline:
            found.append(int(entry.name))
    return found


def wait_until(predicate: Callable[[], bool], timeout_s: float, period_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()


# ----------------------------------------------------------------------------- fleets
@dataclass
class Fleet:
    """N instances of one autopilot, each watched; homes `spacing_m` apart along east, or
    where `homes_m` (east, north of the first's default home) says."""

    instances: list[Instance]
    watches: list[Watch]
    workdir: Path
    ready_after_s: list[float]
    """Per instance: wall seconds from its start until ready to arm (at the boot speedup)."""


@contextlib.contextmanager
def fleet(
    autopilot: str,
    count: int,
    *,
    spacing_m: float = 10.0,
    boot_speedup: float = 5.0,
    ready_timeout_s: float = 90.0,
    extra_params: dict[str, float] | None = None,
    homes_m: list[tuple[float, float]] | None = None,
) -> Iterator[Fleet]:
    """Start `count` instances, wait until each is ready (per the adapter's own readiness
    rule), ArduPilot booted at `boot_speedup` and then switched to real time (SIM_SPEEDUP 1,
    since agents run on the wall clock); stop everything on exit."""
    if homes_m is None:
        homes_m = [(k * spacing_m, 0.0) for k in range(count)]
    assert len(homes_m) == count, (homes_m, count)
    workdir = Path(tempfile.mkdtemp(prefix=f"sf-sitl-{autopilot}-"))
    found_ap, found_px4 = find_ardupilot(), find_px4()
    if autopilot == "ardupilot":
        reservation = reserve("ardupilot", count, ARDUPILOT_MAX_INSTANCE, ardupilot_ports)
    else:
        reservation = reserve("px4", count, PX4_MAX_INSTANCE, px4_ports)
    instances: list[Instance] = []
    watches: list[Watch] = []
    t0 = time.monotonic()
    try:
        for k, number in enumerate(reservation.instances):
            where = workdir / f"{autopilot}{number}"
            if autopilot == "ardupilot":
                assert found_ap is not None, "no ArduPilot SITL (the fixture skips first)"
                home = offset_of(HOME, *homes_m[k])
                instances.append(
                    start_ardupilot(found_ap, number, where, home, boot_speedup, extra_params)
                )
            else:
                assert found_px4 is not None, "no PX4 SITL (the fixture skips first)"
                home = offset_of(PX4_HOME, *homes_m[k])
                bin_dir = px4_bin_dir(found_px4, workdir)
                instances.append(start_px4(found_px4, number, where, home, bin_dir))
        for inst in instances:
            watch = Watch(inst)
            watch.start()
            watches.append(watch)
        ready_at: dict[int, float] = {}
        while len(ready_at) < len(watches) and time.monotonic() - t0 < ready_timeout_s:
            for k, watch in enumerate(watches):
                if k not in ready_at and watch.ready():
                    ready_at[k] = time.monotonic() - watch.instance.process.started_s
            time.sleep(0.05)
        for k, watch in enumerate(watches):
            if k not in ready_at:
                reason = watch.flavour.readiness(watch.telemetry, require_gps=True)
                raise AssertionError(
                    f"{watch.instance.process.name} not ready: {reason}\n"
                    f"{watch.instance.process.log_tail()}"
                )
        if autopilot == "ardupilot" and boot_speedup != 1.0:
            for watch in watches:
                watch.set_param("SIM_SPEEDUP", 1.0)
        yield Fleet(instances, watches, workdir, [ready_at[k] for k in range(len(watches))])
    finally:
        for watch in watches:
            watch.close()
        for inst in instances:
            inst.process.stop()
        reservation.release()
        shutil.rmtree(workdir, ignore_errors=True)
