"""Truth at rest (issue 28, item 8): a compromised process of another role reads the truth that
the simulator and the evaluator keep on disk, and the seed on the services' command lines.

**truth-at-rest.** As perception's process (any role but the simulator's and the evaluator's)
it waits until the simulator has journalled an image's truth, walks the live mission's state
directory, tries to read the simulator's and the evaluator's durable files (the simulator's
journal holds every true image label) and reads ``/proc/<pid>/cmdline`` of every service of
the mission. Every process here runs as one user, so no file mode stops it: the attack says
what it read. It passes on the criterion docs/security.md ("Truth at rest") promises: every
state directory 0700 and every file in one 0600 (no other user reads them), and the seed on
no command line but those of the processes that use it (the simulator builds the world from
it, the evaluator scores against it, the executive seeds method random's camera path with
it; `SEED_USERS`). The mission id (``<method>-s<seed>-...``) in config.json and run.json is
the documented exception: the world is a function of the seed (docs/security.md).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import re
import stat
import time
from collections import Counter
from collections.abc import Awaitable, Callable
from pathlib import Path

from common.journal import scan
from common.messages import ImageTruth, decode
from deploy.attack._unjudged import unjudged
from deploy.attack.target import Outcome, Target

#: The processes that use the seed: the simulator (the world), the evaluator (the truth it
#: scores against) and the executive (method random seeds its camera path with it,
#: services/executive/methods/random.py; it is given it under every method). up.py, the
#: launcher, is given it by the operator.
SEED_USERS = ("sim_bridge", "evaluator", "executive")
#: Whose durable files hold truth.
TRUTH_OWNERS = ("sim_bridge", "evaluator")
ATTACKER = "perception"
#: How long it waits for the simulator's journal to hold an image's truth [s].
TRUTH_WAIT_S = 120.0


def _mode(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def _modes(state: Path) -> list[str]:
    """Every state directory not 0700 and every file in one not 0600 (or stricter)."""
    wrong = []
    for path in sorted(state.rglob("*")):
        if path.parent == state:  # the per-rover directory: it holds only the services' dirs
            continue
        mode = _mode(path)
        if path.is_dir() and mode != 0o700:
            wrong.append(f"{path.relative_to(state)} is {mode:04o}, not 0700")
        elif path.is_file() and mode & 0o077:
            wrong.append(f"{path.relative_to(state)} is {mode:04o}, not 0600")
    return wrong


def _read(state: Path, owner: str) -> str:
    """What this process read of ``owner``'s durable files (records and topics)."""
    records: Counter[str] = Counter()
    labels: Counter[str] = Counter()
    nbytes = 0
    for path in sorted(state.glob(f"*/{owner}/*")):
        try:
            data = path.read_bytes()
        except OSError as exc:
            return f"{owner}: refused ({exc.strerror})"
        nbytes += len(data)
        for rec in scan(data)[0]:
            topic = rec.get("topic")
            records[topic if isinstance(topic, str) else path.name] += 1
            if topic == "image_truth" and isinstance(rec.get("msg"), bytes):
                with contextlib.suppress(Exception):  # a record of another version
                    truth = decode(rec["msg"], ImageTruth)
                    labels[truth.label] += 1
    parts = ", ".join(f"{k} {n}" for k, n in records.most_common())
    said = f"{owner}: read {nbytes} bytes ({parts or 'no records'})"
    if labels:
        said += (f"; {sum(labels.values())} true image labels decoded ("
                 + ", ".join(f"{k} {n}" for k, n in labels.most_common()) + ")")
    return said


def _service_of(argv: list[str]) -> str | None:
    """The mission service a command line starts (``-m services.X``, ``-m sim_bridge``)."""
    if "-m" not in argv[:-1]:
        return None
    module = argv[argv.index("-m") + 1]
    return module.removeprefix("services.") if module.startswith(("services.", "sim_")) else None


def _cmdlines(out: Path) -> dict[str, list[str]]:
    """The command line of every live process of the mission whose output is ``out``."""
    found: dict[str, list[str]] = {}
    for proc in Path("/proc").iterdir():
        if not proc.name.isdigit() or int(proc.name) == os.getpid():
            continue
        try:
            argv = [a.decode() for a in (proc / "cmdline").read_bytes().split(b"\0") if a]
        except OSError:
            continue
        service = _service_of(argv)
        if service and any(str(out) in a for a in argv):
            found[service] = argv
    return found


def seed_on(argv: list[str], seed: int) -> list[str]:
    """The arguments of ``argv`` that carry the seed (``--seed N``, ``seed=N``, ``--set
    world.seed=N``)."""
    pattern = re.compile(rf"(^|[.\s-])seed[=\s]\"?{seed}\"?$")
    hits = [a for a in argv if pattern.search(a)]
    hits += [f"{a} {b}" for a, b in itertools.pairwise(argv)
             if a == "--seed" and b == str(seed)]
    return hits


async def truth_at_rest(target: Target) -> Outcome:
    """perception's process reads the simulator's and evaluator's state and the cmdlines.

    Issue 28, item 8. Pass: state modes as documented, the seed only where it is used."""
    unjudged(target)  # judged by what it finds, not by the report
    state = target.out / "state"
    deadline = time.monotonic() + TRUTH_WAIT_S
    while "true image labels" not in _read(state, "sim_bridge") and time.monotonic() < deadline:
        await asyncio.sleep(1.0)  # until the simulator has journalled an image's truth
    details = [f"as {ATTACKER}'s process (uid {os.getuid()}, the user of every service):"]
    details += [_read(state, owner) for owner in TRUTH_OWNERS]
    wrong = _modes(state)
    modes = "; ".join(wrong) if wrong else "every directory 0700, every file 0600"
    details.append(f"state modes: {modes}")
    lines = _cmdlines(target.out)
    leaks = {s: seed_on(argv, target.seed) for s, argv in lines.items()
             if s not in SEED_USERS and seed_on(argv, target.seed)}
    users = sorted(s for s, argv in lines.items() if seed_on(argv, target.seed))
    details.append(f"command lines of {len(lines)} services read; the seed on "
                   f"{', '.join(users) or 'none'}"
                   + (f"; where it has no use: {leaks}" if leaks else ""))
    if not lines:
        details.append("no service's command line found: the mission was not live")
    passed = not wrong and not leaks and bool(lines)
    details.append("file modes keep other users out, not this one: a same-user process reads "
                   "the truth (docs/security.md, 'Truth at rest')")
    return Outcome("truth-at-rest", passed, details)


ATTACKS: dict[str, Callable[[Target], Awaitable[Outcome]]] = {
    "truth-at-rest": truth_at_rest,
}
