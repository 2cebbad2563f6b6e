"""The coverage worker process: ``python -m alice.service.coverage_worker [--nice N]``.

One plain child of the daemon (``alice.service.coverage_process``), no multiprocessing: it
reads request frames (``alice.service.coverage_wire``) from its stdin, runs
``compute_nu_bar`` on each and writes the reply frame to its stdout, one at a time. It
imports only what ν̄ needs (this module, the wire module, ``alice.learning.rough_sets``,
numpy and the standard library; ``tests/service/test_daemon_imports.py`` checks the running
worker's ``sys.modules``).

* Named ``alice-coverage`` (its comm, what ps and top show), nice'd by ``--nice``.
* Ignores SIGINT: a Ctrl-C in a terminal reaches the whole process group, and stopping the
  worker is the daemon's decision.
* Exits when its stdin reaches end of file: the daemon closed it, or died — even a daemon
  killed with SIGKILL closes its end of the pipe, so no worker outlives its daemon.
* Its stdout is the protocol's alone: file descriptor 1 is pointed at stderr once the
  protocol has its own copy, so a stray print (numpy's warnings go to stderr anyway) lands
  in the journal instead of garbling a reply.
"""

from __future__ import annotations

import signal

signal.signal(signal.SIGINT, signal.SIG_IGN)  # first, before the imports take their time

import argparse  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
from typing import BinaryIO  # noqa: E402

WORKER_NAME = "alice-coverage"  # what ps and top show for the worker (its comm)


def name_process(name: str) -> None:
    """Set the kernel's name (comm) of this process; a no-op where /proc does not allow it."""
    try:
        with open("/proc/self/comm", "w", encoding="ascii") as comm:
            comm.write(name[:15])
    except OSError:
        pass


def read_exactly(stream: BinaryIO, n: int) -> bytes | None:
    """``n`` bytes from ``stream``; None at end of file before the first byte."""
    chunks: list[bytes] = []
    got = 0
    while got < n:
        chunk = stream.read(n - got)
        if not chunk:
            if got == 0:
                return None
            raise EOFError(f"end of file after {got} of {n} bytes")
        chunks.append(chunk)
        got += len(chunk)
    return b"".join(chunks)


def serve(requests: BinaryIO, replies: BinaryIO) -> int:
    """Answer request frames until ``requests`` ends; the exit status (0 at a clean end)."""
    from alice.learning.rough_sets import compute_nu_bar
    from alice.service import coverage_wire as wire

    while True:
        header = read_exactly(requests, wire.HEADER.size)
        if header is None:
            return 0  # the daemon closed the pipe or is gone
        try:
            _, length = wire.parse_header(header, frozenset({wire.REQUEST}))
            payload = read_exactly(requests, length) or b""
        except (wire.WireError, EOFError) as exc:
            print(f"alice-coverage: unreadable request, exiting: {exc}", file=sys.stderr)
            return 2  # the stream is out of step: the daemon starts a new worker
        try:  # the payload was read whole: a bad one is answered, the stream stays in step
            reply = wire.encode_result(compute_nu_bar(wire.decode_request(payload)))
        except Exception as exc:  # a bad request: the daemon reports it and carries on
            reply = wire.encode_error(f"{type(exc).__name__}: {exc}")
        replies.write(reply)
        replies.flush()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="alice-coverage", description=__doc__)
    parser.add_argument("--nice", type=int, default=0, help="added to the worker's nice value")
    args = parser.parse_args(argv)
    name_process(WORKER_NAME)
    if args.nice:
        os.nice(args.nice)
    replies = os.fdopen(os.dup(sys.stdout.fileno()), "wb")
    os.dup2(sys.stderr.fileno(), sys.stdout.fileno())
    try:
        return serve(sys.stdin.buffer, replies)
    except BrokenPipeError:  # the daemon died while we computed: nobody to answer
        return 0


if __name__ == "__main__":
    sys.exit(main())
