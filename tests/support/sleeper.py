"""A process that writes what it is told, then sleeps and exits 0: the launcher tests' mission.

``python -m tests.support.sleeper SECONDS [--long-line BYTES]``: with ``--long-line`` it first
prints one line of that many bytes and a line with a terminal escape, as a misbehaving child
might, then "still writing" (proof that its output never blocked).
"""

import argparse
import sys
import time

parser = argparse.ArgumentParser()
parser.add_argument("seconds", type=float)
parser.add_argument("--long-line", type=int, default=0)
args = parser.parse_args()
if args.long_line:
    sys.stdout.write("x" * args.long_line + "\n")
    sys.stdout.write("escape \x1b[31mred\x1b[0m end\n")
    for i in range(2000):  # more than a pipe holds: blocks for good if nobody reads
        sys.stdout.write(f"filler {i:05d} " + "y" * 60 + "\n")
    print("still writing", flush=True)
time.sleep(args.seconds)
print("sleeper done", flush=True)
