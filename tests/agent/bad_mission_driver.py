"""Runs ``weedmap-agent validate`` and ``run`` on each mission file named in a JSON list, in one
process, and prints one JSON line per file and command: the exit status and what was written to
stderr, or the traceback of an exception that escaped ``main``, or ``hang`` when one took longer
than ``--limit-s``. The bad-mission corpus test runs it as a subprocess.

    python tests/agent/bad_mission_driver.py LIST.json [--limit-s S]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import signal
import sys
import traceback
from pathlib import Path


class Hang(Exception):
    pass


def _alarm(signum: int, frame: object) -> None:
    raise Hang()


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("files")
    parser.add_argument("--limit-s", type=int, default=20)
    args = parser.parse_args()
    from agent.cli import main as cli

    signal.signal(signal.SIGALRM, _alarm)
    accepted = False
    for path in json.loads(Path(args.files).read_text()):
        for command in (["validate", path], ["run", path, "--quiet"]):
            err = io.StringIO()
            out: dict[str, object] = {"path": path, "command": command[0]}
            if command[0] == "run" and accepted:  # a file validate accepts is a finding already: not flown
                print(json.dumps({**out, "rc": "not run", "stderr": ""}), flush=True)
                continue
            signal.alarm(args.limit_s)
            try:
                with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
                    out["rc"] = cli(command)
            except Hang:
                out["rc"] = "hang"
            except BaseException:  # noqa: BLE001 - whatever escapes is the finding
                out["rc"] = "traceback"
                err.write(traceback.format_exc())
            finally:
                signal.alarm(0)
            out["stderr"] = err.getvalue()
            accepted = command[0] == "validate" and out["rc"] == 0
            print(json.dumps(out), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
