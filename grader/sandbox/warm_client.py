"""The kernel process jupyter_client sees for a warm kernel.

``python -I -S .../grader/sandbox/warm_client.py SOCKET CONFIG -- KERNEL_ARGS...`` asks the warm
parent (:mod:`grader.sandbox.zygote`) for a sandboxed kernel and stays alive as long as it
runs: jupyter_client polls and kills *this* process, and the warm parent's child that owns
the sandbox kills it the moment this connection closes (for any reason: exit, SIGKILL). Its
exit status is the kernel's. Standard library only (it runs without site-packages): it
starts in a few milliseconds, one per kernel.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys


def main(argv: list[str]) -> None:
    split = argv.index("--")
    sock_path, cfg_path = argv[0], argv[1]
    kernel_argv = argv[split + 1:]
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # interrupts travel as messages to the kernel
    s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        s.connect(sock_path)
        s.sendall(json.dumps({"config": cfg_path, "argv": kernel_argv}).encode() + b"\n")
        code = s.recv(1)
    except OSError as exc:
        print(f"warm kernel: {exc}", file=sys.stderr)
        os._exit(1)
    os._exit(code[0] if code else 1)


if __name__ == "__main__":
    main(sys.argv[1:])
