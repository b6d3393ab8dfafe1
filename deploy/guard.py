"""``python -m deploy.guard PARENT_PID -- PROGRAM ARGS...``: exec a program that gets SIGTERM
when its parent dies.

Every service runs in its own session so that a terminal's Ctrl-C reaches its supervisor
(``deploy/up.py``), which stops them deliberately; so does every mission's up.py under the study
runner. If the supervising process is killed outright (``kill -9``, a lost Ray worker, the
OOM killer) nothing would stop its children, and they would keep a router port and the cores
busy. On Linux, PR_SET_PDEATHSIG asks the kernel to send SIGTERM when the parent dies (it
survives ``exec``): a service then stops as on Ctrl-C, an up.py stops every service. Elsewhere
the program is exec'd without the guard.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1  # <linux/prctl.h>


def guarded(argv: list[str]) -> list[str]:
    """``argv`` run behind the guard, with this process as the parent it watches."""
    return [sys.executable, "-m", "deploy.guard", str(os.getpid()), "--", *argv]


def main(argv: list[str]) -> int:
    if len(argv) < 3 or argv[1] != "--":
        print("usage: python -m deploy.guard PARENT_PID -- PROGRAM ARGS...", file=sys.stderr)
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
