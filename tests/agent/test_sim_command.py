"""``weedmap-agent sim``'s arguments: each bad one refused with its reason (exit 2), never a traceback."""

from __future__ import annotations

import socket

import pytest

from agent.cli import main


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--speedup", "0"], "--speedup: expected a number in (0, 100]"),
        (["--speedup", "-1"], "--speedup: expected a number in (0, 100]"),
        (["--speedup", "nan"], "--speedup: expected a number in (0, 100]"),
        (["--speedup", "1e9"], "--speedup: expected a number in (0, 100]"),
        (["--speedup", "fast"], "--speedup: expected a number in (0, 100]"),
        (["--home", "0,0,nan"], "--home: altitude must be a finite number"),
        (["--home", "0,0,1e308"], "--home: altitude must be a finite number"),
        (["--home", "91,0,0"], "--home: latitude must be in (-90, 90)"),
        (["--home", "1,2"], "--home: expected LAT,LON,ALT"),
        (["--listen", "tcp:nowhere"], "--listen"),
    ],
)
def test_a_bad_argument_is_refused_with_its_reason(
    args: list[str], needle: str, capsys: pytest.CaptureFixture[str]
) -> None:
    with pytest.raises(SystemExit) as exit_:
        code = main(["sim", *args])
        raise SystemExit(code)
    assert exit_.value.code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert needle in err and "Traceback" not in err, err


def test_a_port_in_use_and_a_host_that_does_not_resolve_are_refused(capsys: pytest.CaptureFixture[str]) -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 0))
        port = taken.getsockname()[1]
        assert main(["sim", "--listen", f"udpin:127.0.0.1:{port}"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "cannot open it" in err and "Address already in use" in err and "Traceback" not in err, err
    assert main(["sim", "--listen", "udpout:no.such.host.invalid:14550"]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "cannot open it" in err and "Traceback" not in err, err
