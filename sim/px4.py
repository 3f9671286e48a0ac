"""PX4 SITL with its built-in SIH quadrotor, the real PX4 firmware, started for a flight: on an
instance of its own (``-i N``: its ports shift by N, its system id is N + 1), in a directory of its
own (fresh parameters), faster than real time (``PX4_SIM_SPEED_FACTOR``), stopped at the end. The
binary is ``../shared/px4/bin/px4`` beside the checkout, or ``$PX4_SITL``.

    with px4_sitl(speedup=5) as px4:
        connect = f"udpin:127.0.0.1:{px4.offboard_port}"   # its onboard link, where the agent listens
        pilot = f"udpout:127.0.0.1:{px4.gcs_port}"          # its ground-station link

PX4 runs its commands (``param``, ``commander``, ...) as ``px4-NAME`` links to its own binary,
found on its PATH beside it: they are made in the working directory's ``bin/``, since a copy of
the firmware's directory may hold them as plain files.
"""

from __future__ import annotations

import contextlib
import os
import random
import subprocess
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

PX4_DIR = Path(__file__).resolve().parents[2] / "shared" / "px4"


def px4_binary() -> Path:
    return Path(os.environ.get("PX4_SITL", PX4_DIR / "bin" / "px4"))


@dataclass
class Px4:
    process: subprocess.Popen[bytes]
    instance: int
    cwd: Path
    speedup: float
    started_s: float = field(default_factory=time.monotonic)

    @property
    def system_id(self) -> int:
        return self.instance + 1

    @property
    def offboard_port(self) -> int:
        """Where PX4 sends its onboard (offboard, companion) link: the agent listens here."""
        return 14540 + self.instance

    @property
    def gcs_port(self) -> int:
        """Where PX4 listens for a ground station (it answers whoever sends to it)."""
        return 18570 + self.instance

    @property
    def log_path(self) -> Path:
        return self.cwd / "px4.log"


def _commands_dir(binary: Path, where: Path) -> Path:
    """``where/bin`` with ``px4`` linked to the firmware and each ``px4-NAME`` command linked to it."""
    bin_dir = where / "bin"
    bin_dir.mkdir(parents=True, exist_ok=True)
    (bin_dir / "px4").symlink_to(binary.resolve())
    for entry in binary.parent.iterdir():
        name = entry.name
        if not name.startswith("px4-") or (bin_dir / name).exists():
            continue
        if name.endswith(".sh"):
            (bin_dir / name).write_bytes(entry.read_bytes())
        else:
            (bin_dir / name).symlink_to("px4")
    return bin_dir


@contextlib.contextmanager
def px4_sitl(*, speedup: float = 5.0, cwd: Path | None = None, instance: int | None = None) -> Iterator[Px4]:
    """PX4 SITL SIH (``sihsim_quadx``, default parameters, home in Zurich) until the block ends."""
    binary = px4_binary()
    if not binary.is_file():
        raise FileNotFoundError(f"no PX4 SITL binary at {binary} (set $PX4_SITL)")
    etc = binary.resolve().parent.parent / "etc"
    instance = random.randrange(1, 10) if instance is None else instance
    with contextlib.ExitStack() as stack:
        where = cwd if cwd is not None else Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="px4-")))
        where.mkdir(parents=True, exist_ok=True)
        bin_dir = _commands_dir(binary, where)
        env = {
            **os.environ,
            "PX4_SIM_MODEL": "sihsim_quadx",
            "PX4_SIMULATOR": "sihsim",
            "PX4_SIM_SPEED_FACTOR": f"{speedup:g}",
            "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}",
        }
        with open(where / "px4.log", "wb") as out:
            process = subprocess.Popen(
                [str(bin_dir / "px4"), "-d", "-i", str(instance), str(etc)],
                cwd=where,
                env=env,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        try:
            yield Px4(process, instance, where, speedup)
        finally:
            process.terminate()
            try:
                process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
