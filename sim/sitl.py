"""ArduCopter SITL, the real autopilot firmware, started for a flight: on a random instance, in a
directory of its own, stopped at the end; and MAVProxy routing it to UDP as ``sim_vehicle.py``
would. The binary is ``../shared/sitl/arducopter`` beside the checkout, or ``$ARDUPILOT_SITL``.

    with arducopter_sitl(speedup=5) as sitl:
        connect = f"tcp:127.0.0.1:{sitl.port}"       # SERIAL0; sitl.pilot_port is SERIAL1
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


@contextlib.contextmanager
def arducopter_sitl(
    *, speedup: float = 5.0, cwd: Path | None = None, instance: int | None = None, parameters: str = ""
) -> Iterator[Sitl]:
    """ArduCopter SITL (quad ``+`` frame, default parameters, home at CMAC) until the block ends;
    ``parameters`` (``NAME VALUE`` lines) are set on top of the defaults from boot."""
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
        args = ["--model", "+", "--speedup", f"{speedup:g}", "--defaults", defaults, f"-I{instance}", "--wipe"]
        process = subprocess.Popen(
            [str(binary), *args],
            cwd=where,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        try:
            yield Sitl(process, instance, where, speedup)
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
