"""ArduCopter SITL, the real autopilot firmware, started for a flight: on a random instance, in a
directory of its own, stopped at the end; and MAVProxy routing it to UDP as ``sim_vehicle.py``
would. The binary is ``../shared/sitl/arducopter`` beside the checkout, or ``$ARDUPILOT_SITL``.

    with arducopter_sitl(speedup=5) as sitl:
        connect = f"tcp:127.0.0.1:{sitl.port}"       # SERIAL0; sitl.pilot_port is SERIAL1

``settle_speedup`` boots it faster than it will fly: ArduCopter waits for a client on SERIAL0
before it boots (``boot`` starts that at once, at the flight's speed-up), and its GPS and EKF
then take 20 to 40 s of vehicle time to pass the pre-arm checks; with ``settle_speedup=20`` a
probe on SERIAL0 waits for them at 20 times the wall clock, sets ``SIM_SPEEDUP`` to ``speedup``
and hangs up, and the flight's client meets a vehicle ready to arm (about 2 s of wall time
instead of 5.6 at 5 times).
"""

from __future__ import annotations

import contextlib
import os
import random
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from pymavlink import mavutil

SITL_DIR = Path(__file__).resolve().parents[2] / "shared" / "sitl"
PARAMETER_FILES = ("copter.parm", "rtl7m.parm")  # ArduPilot's copter defaults; RTL_ALT at the mission's 7 m


def sitl_binary() -> Path:
    return Path(os.environ.get("ARDUPILOT_SITL", SITL_DIR / "arducopter"))


def mavproxy_binary() -> str | None:
    return shutil.which("mavproxy.py")


@dataclass
class Sitl:
    process: subprocess.Popen[bytes]
    instance: int
    cwd: Path
    speedup: float
    started_s: float = field(default_factory=time.monotonic)

    @property
    def port(self) -> int:
        """SERIAL0's TCP port."""
        return 5760 + 10 * self.instance

    @property
    def pilot_port(self) -> int:
        """SERIAL1's TCP port (a ground station's)."""
        return 5762 + 10 * self.instance


SETTLE_TIMEOUT_S = 60.0  # wall seconds for a settling boot to pass its pre-arm checks


class SitlSettleError(RuntimeError):
    """ArduCopter SITL did not pass its pre-arm checks, or take its flight speed-up, in time."""


def _probe(port: int, deadline: float, timeout_s: float) -> mavutil.mavfile:
    """A client on SERIAL0 (TCP ``port``), once ArduCopter's first HEARTBEAT came: it boots."""
    while True:  # SITL opens its port a moment after it starts
        try:
            link = mavutil.mavlink_connection(f"tcp:127.0.0.1:{port}", source_system=254, autoreconnect=False)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise SitlSettleError(f"SITL's SERIAL0 (TCP {port}) did not open in {timeout_s:g} s") from None
            time.sleep(0.05)
    if link.wait_heartbeat(timeout=max(0.1, deadline - time.monotonic())) is None:
        link.close()
        raise SitlSettleError(f"no HEARTBEAT from SITL on TCP {port} in {timeout_s:g} s")
    return link


def _booting(port: int, timeout_s: float = SETTLE_TIMEOUT_S) -> None:
    """Start ArduCopter's boot (a client on SERIAL0 until its first HEARTBEAT) and hang up."""
    _probe(port, time.monotonic() + timeout_s, timeout_s).close()


def _settled(port: int, speedup: float, timeout_s: float = SETTLE_TIMEOUT_S) -> None:
    """On SERIAL0 (TCP ``port``): boot ArduCopter, wait until SYS_STATUS says its pre-arm checks
    pass, set ``SIM_SPEEDUP`` to ``speedup`` (read back), and hang up."""
    deadline = time.monotonic() + timeout_s
    link = _probe(port, deadline, timeout_s)
    try:
        link.mav.request_data_stream_send(link.target_system, link.target_component, 0, 4, 1)
        prearm = mavutil.mavlink.MAV_SYS_STATUS_PREARM_CHECK
        while True:
            msg = link.recv_match(type="SYS_STATUS", blocking=True, timeout=1.0)
            if msg is not None and msg.onboard_control_sensors_health & prearm:
                break
            if time.monotonic() > deadline:
                raise SitlSettleError(f"SITL's pre-arm checks did not pass in {timeout_s:g} s")
        real32 = mavutil.mavlink.MAV_PARAM_TYPE_REAL32
        while True:
            link.mav.param_set_send(link.target_system, link.target_component, b"SIM_SPEEDUP", speedup, real32)
            msg = link.recv_match(type="PARAM_VALUE", blocking=True, timeout=1.0)
            if msg is not None and msg.param_id == "SIM_SPEEDUP" and abs(msg.param_value - speedup) < 1e-6:
                return
            if time.monotonic() > deadline:
                raise SitlSettleError(f"SITL did not take SIM_SPEEDUP {speedup:g} in {timeout_s:g} s")
    finally:
        link.close()


@contextlib.contextmanager
def arducopter_sitl(
    *,
    speedup: float = 5.0,
    cwd: Path | None = None,
    instance: int | None = None,
    parameters: str = "",
    settle_speedup: float | None = None,
    boot: bool = False,
) -> Iterator[Sitl]:
    """ArduCopter SITL (quad ``+`` frame, default parameters, home at CMAC) until the block ends;
    ``parameters`` (``NAME VALUE`` lines) are set on top of the defaults from boot; with
    ``settle_speedup``, booted at that speed-up until ready to arm, then flying at ``speedup``;
    with ``boot``, booting from the start (as a vehicle powered on before the agent connects),
    where without it ArduCopter waits for its first client on SERIAL0 to boot."""
    binary = sitl_binary()
    if not binary.is_file():
        raise FileNotFoundError(f"no ArduCopter SITL binary at {binary} (set $ARDUPILOT_SITL)")
    instance = random.randrange(10, 60) if instance is None else instance
    files = [str(binary.parent / p) for p in PARAMETER_FILES]
    with contextlib.ExitStack() as stack:
        where = cwd if cwd is not None else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="sitl-")))
        where.mkdir(parents=True, exist_ok=True)
        if parameters:
            (where / "extra.parm").write_text(parameters)
            files.append(str(where / "extra.parm"))
        defaults = ",".join(files)
        boot_speedup = speedup if settle_speedup is None else settle_speedup
        args = ["--model", "+", "--speedup", f"{boot_speedup:g}", "--defaults", defaults, f"-I{instance}", "--wipe"]
        process = subprocess.Popen(
            [str(binary), *args],
            cwd=where,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            sitl = Sitl(process, instance, where, speedup)
            if settle_speedup is not None:
                _settled(sitl.port, speedup)
            elif boot:
                _booting(sitl.port)
            yield sitl
        finally:
            process.kill()
            process.wait()


@contextlib.contextmanager
def mavproxy_route(tcp_port: int, udp_port: int, *, cwd: Path | None = None) -> Iterator[None]:
    """MAVProxy (``mavproxy.py`` from PyPI) from TCP ``tcp_port`` out to UDP ``udp_port``, headless."""
    binary = mavproxy_binary()
    if binary is None:
        raise FileNotFoundError("no mavproxy.py on PATH (pip install MAVProxy)")
    with contextlib.ExitStack() as stack:
        where = cwd if cwd is not None else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="mavproxy-")))
        where.mkdir(parents=True, exist_ok=True)
        process = subprocess.Popen(
            [
                binary,
                f"--master=tcp:127.0.0.1:{tcp_port}",
                f"--out=udp:127.0.0.1:{udp_port}",
                "--daemon",
                "--non-interactive",
                f"--state-basedir={where}",
            ],
            cwd=where,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            yield
        finally:
            process.kill()
            process.wait()
