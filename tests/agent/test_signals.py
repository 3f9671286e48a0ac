"""SIGTERM and SIGINT sent to this very process: recorded as end requests, never its default
action, and the handlers put back afterwards."""

from __future__ import annotations

import asyncio
import os
import signal

from agent.signals import EndRequest, deferred_signals, ending_on_signals


def test_signals_in_a_running_loop_become_end_requests() -> None:
    async def run() -> EndRequest:
        request = EndRequest()
        with ending_on_signals(request):
            os.kill(os.getpid(), signal.SIGTERM)
            async with asyncio.timeout(5.0):
                await request.first.wait()
            assert not request.second.is_set()
            os.kill(os.getpid(), signal.SIGINT)
            async with asyncio.timeout(5.0):
                await request.second.wait()
        return request

    request = asyncio.run(run())
    assert request.reason == "SIGTERM" and request.count == 2 and request.exit_code == 143
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back


def test_signals_while_the_run_directory_is_written_wait_for_it() -> None:
    request = EndRequest()
    before = signal.getsignal(signal.SIGTERM)
    with deferred_signals(request):
        os.kill(os.getpid(), signal.SIGINT)  # delivered to the handler at once, in this thread
        written = True
    assert written and request.reason == "SIGINT" and request.exit_code == 130
    assert signal.getsignal(signal.SIGTERM) == before and EndRequest().exit_code is None
