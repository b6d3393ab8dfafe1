"""A process that fails at once: for the launcher's restart-policy test."""

import sys

print("crasher: failing on purpose", flush=True)
sys.exit(3)
