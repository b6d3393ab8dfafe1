"""``python -m deploy.study.guard PARENT_PID -- PROGRAM ARGS...``: exec a program that gets SIGTERM
when its parent dies.

A mission's ``deploy/up.py`` runs in its own session so that a terminal's Ctrl-C reaches the
study runner, which stops missions deliberately. If the process that started it is killed
outright (a Ray worker lost, ``kill -9`` of a local runner), nothing would stop the mission and
its services would keep a router port and two cores busy. On Linux, PR_SET_PDEATHSIG asks the
kernel to send SIGTERM on the parent's death (it survives ``exec``); up.py then stops every
service as on Ctrl-C. Elsewhere the program is exec'd without the guard.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--":
        print("usage: python -m deploy.study.guard PARENT_PID -- PROGRAM ARGS...", file=sys.stderr)
        return 2
    parent, program = int(argv[0]), argv[2:]
    if sys.platform.startswith("linux"):
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, signal.SIGTERM) != 0:
            print(f"guard: prctl failed (errno {ctypes.get_errno()})", file=sys.stderr)
        if os.getppid() != parent:  # the parent died before the guard was armed
            return 143
    os.execv(program[0], program)
    return 127  # not reached


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
