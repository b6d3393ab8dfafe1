"""Bring up the rover stack and run a mission: ``python deploy/up.py``.

Starts the Zenoh router and every service of the deployment file as its own OS process, waits
until each has raised its liveliness token (naming any that did not, with its last log lines),
shows mission progress (a live status view on a terminal, one line per mission minute
elsewhere; `deploy.progress`), and stops everything cleanly on Ctrl-C or when the mission ends.
A service that dies is restarted according to its restart policy. Exit codes: 0 the mission ran
its length and was scored; 1 a critical service failed for good (or did not come up); 3
(``EXIT_ABORTED``) the mission was scored but did not run its length (the executive stopped it:
a service gone, a stalled clock, a tipped rover; ``report.json`` ``outcome`` says why); 130
interrupted. Outputs go to ``runs/<timestamp>/`` (or ``--out``): ``config.json``
(the resolved configuration), ``run.json`` (what ran: `common.runinfo`), ``logs/`` (every
service's log; ``--logs`` streams them too), ``mission.mcap`` from the recorder
(``--no-record`` to skip it, ``--foxglove`` to watch live), and from the evaluator
``report.json`` and figures.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import os
import signal
import subprocess
import sys
import time
import tomllib
from pathlib import Path
from typing import get_args

from rich.console import Console
from rich.logging import RichHandler

from common import runinfo
from common.bus import Bus
from common.bus_config import BusConfig, BusSecurity
from common.keys import RoverKeys
from common.messages import Heartbeat, Method
from common.security import (
    ROUTER_ROLE,
    SecurityError,
    check_pki,
    claims_of,
    identity_dir,
    zenoh_client_file,
)
from common.service import apply_overrides, read_config_file
from common.workspace import Workspace
from deploy.launcher import (
    EXIT_ABORTED,
    REPO,
    Deployment,
    ServiceSpec,
    Supervisor,
    python_argv,
)
from deploy.progress import follow as follow_progress
from deploy.progress import terminal

log = logging.getLogger("up")

DEFAULT_DEPLOYMENT = REPO / "deploy" / "deployment.toml"
DEFAULT_CONFIG = REPO / "deploy" / "mission.toml"


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    parser = argparse.ArgumentParser(
        prog="python deploy/up.py",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument(
        "--method",
        choices=get_args(Method),
        default="bl-eto",
        help="exploration method (default: %(default)s)",
    )
    parser.add_argument("--seed", type=int, default=0, help="world seed (default: %(default)s)")
    parser.add_argument(
        "--minutes",
        type=float,
        default=None,
        help="mission length in mission minutes (default: the configuration's "
        "[common.workspace] minutes, 90 in deploy/mission.toml)",
    )
    parser.add_argument(
        "--out",
        type=Path,
        help="output directory of a new mission (default: runs/<timestamp>); one that already "
        "holds a mission is refused",
    )
    parser.add_argument(
        "--resume",
        type=Path,
        metavar="DIR",
        help="continue the mission in DIR (after a crash of the launcher or the machine): same "
        "mission id, seed, method and configuration; every service restores its state",
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=DEFAULT_CONFIG,
        help="service configuration, TOML (default: deploy/mission.toml)",
    )
    parser.add_argument(
        "--deployment",
        type=Path,
        default=DEFAULT_DEPLOYMENT,
        help="processes to run, TOML (default: deploy/deployment.toml)",
    )
    parser.add_argument("--rover-id", default="r1", help="rover namespace (default: r1)")
    parser.add_argument(
        "--port", type=int, default=7447, help="router port on 127.0.0.1 (default: 7447)"
    )
    parser.add_argument(
        "--only", nargs="+", metavar="SERVICE", help="start only these services (plus the router)"
    )
    parser.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="SECTION.KEY=VALUE",
        help="override a configuration value for this run (repeatable): the section is a "
        "service or 'common', values are TOML literals, e.g. --set coarse_planner.planner."
        "horizon=24 --set 'common.time_model.charge=\"measured\"'",
    )
    parser.add_argument(
        "--pki",
        type=Path,
        default=REPO / "runs" / "pki",
        help="the deployment's credentials: the CA and one identity per role and rover, "
        "made by the provisioning step (python -m deploy.pki init), which up.py runs as its "
        "own process when something is missing or expiring; each service gets only its own "
        "identity directory (default: runs/pki; docs/security.md)",
    )
    parser.add_argument(
        "--insecure",
        action="store_true",
        help="no authentication and no access control (plain tcp): an explicit opt-out",
    )
    parser.add_argument(
        "--logs",
        action="store_true",
        help="stream the services' logs as well (they are always in <out>/logs/)",
    )
    parser.add_argument(
        "--quiet",
        action="store_true",
        help="no live view (plain progress lines) and no service logs, even with --logs",
    )
    parser.add_argument(
        "--no-record",
        action="store_true",
        help="do not record the mission (default: <out>/mission.mcap, services/recorder)",
    )
    parser.add_argument(
        "--foxglove",
        action="store_true",
        help="serve the recorded channels live to the Foxglove app (WebSocket, --foxglove-port)",
    )
    parser.add_argument(
        "--ros",
        action="store_true",
        help="also start the live ROS 2 view (services/ros_bridge: the rover's topics in "
        "rmw_zenoh's wire format, read-only; docs/operations.md, 'ROS 2')",
    )
    parser.add_argument(
        "--foxglove-port",
        type=int,
        default=8765,
        help="port of the live view's WebSocket server on 127.0.0.1 (default: %(default)s)",
    )
    return parser.parse_args(argv)


def select_services(
    services: list[ServiceSpec], only: list[str] | None, ros: bool = False
) -> list[ServiceSpec]:
    """The processes of this run: ``only`` exactly those (a disabled one too); otherwise the
    enabled ones, and the ROS 2 view with ``ros``."""
    asked = set(only or []) | ({"ros_bridge"} if ros else set())
    if only:
        return [s for s in services if s.name in asked]
    return [s for s in services if s.enabled or s.name in asked]


def without(specs: list[ServiceSpec], name: str) -> list[ServiceSpec]:
    """The deployment without service ``name``: nobody waits for it (``--no-record``)."""
    return [
        s.model_copy(update={"start_after": [a for a in s.start_after if a != name]})
        for s in specs
        if s.name != name
    ]


def resolve_config(
    path: Path, overrides: list[str], sections: set[str], out: Path, launch: list[str]
) -> Path:
    """The run's whole configuration (``extends`` resolved, ``--set`` applied), written to
    ``<out>/config.json``: every service reads that file, so the run records what it ran."""
    for item in overrides:
        section = item.partition("=")[0].strip().split(".", 1)[0]
        if section not in sections | {"common"}:
            known = ", ".join(sorted(sections | {"common"}))
            raise ValueError(f"--set {item}: unknown section {section!r} (one of {known})")
        if "." not in item.partition("=")[0]:
            raise ValueError(f"--set {item}: expected SECTION.KEY=VALUE")
    doc = apply_overrides(read_config_file(path), [*overrides, *launch])
    resolved = out / "config.json"
    resolved.write_text(json.dumps(doc, indent=1, sort_keys=True))
    return resolved


def substitutions(
    args: argparse.Namespace, out: Path, endpoint: str, config: Path
) -> dict[str, str]:
    return {
        "config": str(config.resolve()),
        "connect": endpoint,
        "rover_id": args.rover_id,
        "out": str(out.resolve()),
        "seed": str(args.seed),
        "method": args.method,
        "minutes": str(args.minutes),
    }


def configured_minutes(config: Path, overrides: list[str]) -> float:
    """The mission length [min] a configuration file (with ``--set`` overrides) gives:
    its ``[common.workspace]`` minutes."""
    doc = apply_overrides(read_config_file(config), overrides)
    return Workspace.model_validate(doc.get("common", {}).get("workspace", {})).minutes


def mission_length(minutes: float) -> str:
    """The ``--set`` that gives every service the run's length: ``[common.workspace] minutes``
    in the resolved configuration (common/workspace.py), not a flag per service."""
    return f"common.workspace.minutes={float(minutes)!r}"


def expand(spec: ServiceSpec, subs: dict[str, str]) -> list[str]:
    try:
        return [a.format(**subs) for a in spec.args]
    except KeyError as exc:
        raise SystemExit(f"deployment: {spec.name}: unknown substitution {exc}") from exc


def new_mission_id(method: str, seed: int) -> str:
    """Names one run of a mission: ``<method>-s<seed>-<UTC time>-<random>``. Every durable
    state file carries it, so a fresh mission never reads another one's state."""
    return f"{method}-s{seed}-{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{os.urandom(2).hex()}"


def mission_of(out: Path) -> str | None:
    """The mission id an output directory holds (from its run.json), None if it holds none."""
    info = runinfo.read(out)
    return None if info is None else info.get("mission_id")


def resume_args(args: argparse.Namespace) -> str:
    """``--resume DIR``: the mission of DIR continues with its own seed, method, length and
    resolved configuration; returns its mission id (SystemExit if DIR holds no mission)."""
    info = runinfo.read(args.resume)
    if info is None or not info.get("mission_id"):
        raise SystemExit(f"--resume {args.resume}: no mission there (no run.json with its id)")
    if args.overrides:
        raise SystemExit("--resume continues a mission as it was configured: no --set")
    args.out = args.resume
    args.seed, args.method, args.minutes = info["seed"], info["method"], info["minutes"]
    args.config = args.resume / "config.json"
    return str(info["mission_id"])


async def run(args: argparse.Namespace, console: Console | None = None) -> int:
    deployment = Deployment.load(args.deployment)
    if args.resume is not None:
        mission_id = resume_args(args)
        log.info("resuming mission %s in %s", mission_id, args.out)
    else:
        mission_id = new_mission_id(args.method, args.seed)
    if args.minutes is None:
        try:
            args.minutes = configured_minutes(args.config, args.overrides)
        except (ValueError, OSError, tomllib.TOMLDecodeError) as exc:
            log.error("configuration: %s", exc)
            return 2
    out = args.out or REPO / "runs" / time.strftime("%Y%m%d-%H%M%S")
    held = mission_of(out)
    if args.resume is None and (held is not None or (out / "state").exists()):
        log.error(
            "%s already holds mission %s: --resume %s continues it; a new mission needs "
            "another --out", out, held or "(unknown)", out,
        )
        return 2
    out.mkdir(parents=True, exist_ok=True)
    endpoint = f"{'tcp' if args.insecure else 'tls'}/127.0.0.1:{args.port}"
    keys = RoverKeys(args.rover_id)
    pki = args.pki.resolve()
    launch = [  # no pki_dir: each service gets its own identity directory alone (`identity`)
        f"common.bus.security.mode={json.dumps('insecure' if args.insecure else 'mtls')}",
        f"common.mission_id={json.dumps(mission_id)}",
        mission_length(args.minutes),
    ]
    live = [  # the recorder also serves its channels to the Foxglove app
        "recorder.foxglove.enabled=true", f"recorder.foxglove.port={args.foxglove_port}"
    ] if args.foxglove and not args.no_record else []
    try:
        config = resolve_config(
            args.config,
            args.overrides,
            {s.name for s in deployment.services},
            out,
            [*launch, *live],
        )
        if args.insecure:
            log.warning("insecure: no authentication, no access control (--insecure)")
        else:
            provision(pki, args.rover_id)
            observer = zenoh_client_file(pki, "observer", endpoint, args.rover_id)
            (out / observer.name).write_text(observer.read_text())  # this run's port
    except (ValueError, OSError, tomllib.TOMLDecodeError, SecurityError) as exc:
        log.error("configuration: %s", exc)
        return 2
    doc = json.loads(config.read_text())
    info = runinfo.collect(doc, args.seed, args.method, args.minutes)
    runinfo.write(out, {**info, "mission_id": mission_id})
    subs = substitutions(args, out, endpoint, config)
    specs = select_services(deployment.services, args.only, ros=args.ros)
    if args.no_record:
        specs = without(specs, "recorder")
    unknown = set(args.only or []) - {s.name for s in deployment.services}
    if unknown:
        log.error("unknown service(s) in --only: %s", ", ".join(sorted(unknown)))
        return 2

    sup = Supervisor(out, echo=args.logs and not args.quiet, vouch=True)
    if deployment.router.start:
        secured = ["--insecure"] if args.insecure else [
            "--identity", str(identity_dir(pki, ROUTER_ROLE)), "--rover-id", args.rover_id
        ]
        router = ServiceSpec(
            name="router",
            module="deploy.router",
            liveliness=False,
            args=["--listen", endpoint, *secured, "--audit-log", str(out / "logs" / "audit.log")],
            restart="on-failure",
            max_restarts=5,
            heartbeat=False,  # watched by watch_router instead
        )
        sup.add(router, python_argv(router.module, router.args))
    for spec in specs:
        own = [] if args.insecure else identity(pki, spec.name, args.rover_id)
        sup.add(spec, python_argv(spec.module, [*expand(spec, subs), *own]))

    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    t0 = time.monotonic()
    code = 0
    await sup.start_all()
    try:
        bus_config = BusConfig(
            connect=[endpoint],
            connect_timeout_ms=20_000,
            security=BusSecurity(
                mode="insecure" if args.insecure else "mtls",
                role="observer",
                identity_dir=str(identity_dir(pki, "observer", args.rover_id)),
            ),
        )
        async with Bus(bus_config, rover=args.rover_id) as bus:
            guards = [
                asyncio.ensure_future(follow_health(bus, keys, sup)),
                asyncio.ensure_future(follow_claims(bus, keys, sup)),
                asyncio.ensure_future(sup.watchdog()),
            ]
            if "router" in sup.children:
                guards.append(asyncio.ensure_future(watch_router(bus, keys, sup)))
            wanted = [keys.alive(s.name) for s in specs if s.liveliness]
            timeout = max([s.ready_timeout_s for s in specs] or [1.0])

            async def ready(names: list[str]) -> list[str]:
                missing = await bus.wait_alive([keys.alive(n) for n in names], timeout)
                return [k.rsplit("/", 1)[-1] for k in missing]

            async def start_deferred() -> list[str]:
                blocked = await sup.start_deferred(ready, timeout)
                return [keys.alive(n) for n in blocked]

            async def all_up() -> list[str]:
                blocked = await start_deferred()
                return blocked or await bus.wait_alive(wanted, timeout)

            waiting = asyncio.ensure_future(all_up())
            await asyncio.wait(
                {
                    waiting,
                    asyncio.ensure_future(stop.wait()),
                    asyncio.ensure_future(sup.failure.wait()),
                    asyncio.ensure_future(sup.mission_over.wait()),
                },
                return_when=asyncio.FIRST_COMPLETED,
            )
            early_end = sup.mission_over.is_set()  # a very short mission can end first
            if early_end:
                waiting.cancel()
                log.info("mission over while services were still coming up")
            elif not waiting.done():
                waiting.cancel()
                log.error("stopped before every service was up")
                return 1 if sup.failure.is_set() else 130
            missing = [] if early_end else waiting.result()
            if missing:
                names = [k.rsplit("/", 1)[-1] for k in missing]
                log.error("not up after %.0f s: %s", timeout, ", ".join(names))
                sup.report_missing(names)
                return 1
            if not early_end:
                log.info("all %d services up in %.1f s", len(wanted), time.monotonic() - t0)
            if not any(s.mission_end for s in specs):
                log.info("this deployment has no mission process: everything is up, stopping")
                return 0
            services = [s.name for s in specs if s.liveliness]
            recorded = None if args.no_record else out / "mission.mcap"
            live_url = (f"ws://127.0.0.1:{args.foxglove_port} (Foxglove, subprotocol "
                        "foxglove.sdk.v1)") if args.foxglove and not args.no_record else None
            progress = asyncio.ensure_future(
                follow_progress(bus, keys, args.minutes, services, console, out=out,
                                recording=recorded, live_url=live_url, health=sup.health)
            )
            waits = {asyncio.ensure_future(e.wait()) for e in (stop, sup.mission_over, sup.failure)}
            await asyncio.wait(waits, return_when=asyncio.FIRST_COMPLETED)
            progress.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await progress  # its last view: the outcome and the rocks found
            for task in guards:
                task.cancel()
            if sup.failure.is_set():
                code = 1
            elif stop.is_set():
                log.warning("interrupted: stopping every service")
                code = 130
    finally:
        await sup.stop_all()
        failed = [c for c in sup.children.values() if c.failed]
        if failed:
            log.error("failed for good: %s", ", ".join(c.spec.name for c in failed))
            if any(c.spec.critical for c in failed):
                code = code or 1
    record_health(out, sup.health())
    report = out / "report.json"
    if code == 0 and report.exists():
        scored = json.loads(report.read_text())
        print(summary_line(scored), flush=True)
        said = str(scored.get("outcome", ""))
        if said.startswith("aborted"):
            log.error("the mission did not run its length: %s", said)
            code = EXIT_ABORTED
        elif said.startswith("not scored"):
            log.error("the mission was not scored: %s", said)
            code = EXIT_ABORTED
    log.info("outputs in %s (%.1f s wall)", out, time.monotonic() - t0)
    return code


def identity(pki: Path, service: str, rover: str) -> list[str]:
    """The arguments that give a service its own identity directory and nothing else of the
    PKI (`common.security.identity_dir`)."""
    home = json.dumps(str(identity_dir(pki, service, rover)))
    return ["--set", f"bus.security.identity_dir={home}"]


def provision(pki: Path, rover: str) -> list[str]:
    """Make sure this run's identities are there and valid, by a check that reads
    certificates, never the CA key (`common.security.check_pki`). When it finds something to
    issue (a fresh machine, expiring certificates), the provisioning step ``python -m
    deploy.pki init`` runs as a process of its own, the only one that reads the CA key, and
    its output is logged. Returns what the check found; `SecurityError` if provisioning fails
    (e.g. the CA key is kept elsewhere) or leaves something to issue."""
    needed = check_pki(pki, rovers=[rover])
    if not needed:
        return []
    argv = [sys.executable, "-m", "deploy.pki", "init", "--pki", str(pki), "--rover-id", rover]
    log.info("credentials in %s: %s", pki, "; ".join(needed))
    log.info("provisioning, a separate step: %s", " ".join(argv[1:]))
    done = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, check=False)
    for line in (done.stdout + done.stderr).splitlines():
        log.info("provisioning: %s", line)
    if done.returncode != 0:
        raise SecurityError(f"provisioning failed (exit {done.returncode}); run it by hand with "
                            "the CA key: " + " ".join(argv[1:]))
    left = check_pki(pki, rovers=[rover])
    if left:
        raise SecurityError(f"still to issue after provisioning: {'; '.join(left)}")
    return needed


async def follow_claims(bus: Bus, keys: RoverKeys, sup: Supervisor) -> None:
    """Two live sessions claiming one role at once (`common.security.claim_key`) are an
    impostor with its key or a second copy: an alarm for that service (log, health.json, the
    status view). A restarted service waits for its predecessor's claim to go first."""
    live: dict[str, set[str]] = {}
    async for key, up in bus.watch_alive(claims_of(keys.alive_all)):
        alive, _, zid = key.rpartition("/")
        role = alive.rsplit("/", 1)[-1]
        zids = live.setdefault(role, set())
        if up:
            zids.add(zid)
        else:
            zids.discard(zid)
        if len(zids) > 1:
            sup.alarm(role, f"{len(zids)} sessions hold {role}'s identity at once: "
                      f"{', '.join(sorted(zids))} (an impostor with its key, or a second copy)")


async def follow_health(bus: Bus, keys: RoverKeys, sup: Supervisor) -> None:
    """Feed every heartbeat to the supervisor's watchdog."""
    async for _key, beat in bus.subscribe(keys.health_all, Heartbeat):
        sup.heard(beat.service, beat.alarm)


async def watch_router(
    bus: Bus, keys: RoverKeys, sup: Supervisor, period_s: float = 1.0, timeout_s: float = 1.0
) -> None:
    """The router has no heartbeat of its own: ask it for the liveliness tokens it holds (it
    answers in milliseconds); twice unanswered within ``timeout_s`` while its process lives
    means frozen or hung, and it is killed so its watcher restarts it."""
    router = sup.children["router"]
    slow, pid = 0, router.proc.pid if router.proc else None
    while True:
        await asyncio.sleep(period_s)
        if router.proc is None or router.proc.returncode is not None:
            slow = 0
            continue
        if router.proc.pid != pid:  # restarted: give every service time to reconnect
            pid = router.proc.pid
            sup.grace()
        t = time.monotonic()
        with contextlib.suppress(Exception):
            await bus.alive(keys.alive_all, timeout=timeout_s)
        fast = time.monotonic() - t < timeout_s
        if fast:
            sup.bus_ok()
        slow = 0 if fast else slow + 1
        if slow >= 2:
            router.watchdog_kills += 1
            sup.kill(router, f"unanswered for {2 * timeout_s:.0f} s (frozen or hung)")
            slow = 0


def record_health(out: Path, health: dict) -> None:
    """``<out>/health.json``, and the same under ``health`` in report.json: what restarted,
    what the watchdog killed, and what was missing when the mission ended."""
    (out / "health.json").write_text(json.dumps(health, indent=1))
    report = out / "report.json"
    if report.exists():
        data = json.loads(report.read_text())
        data["health"] = health
        tmp = report.with_suffix(".tmp")
        tmp.write_text(json.dumps(data, indent=1))
        tmp.replace(report)


def summary_line(report: dict) -> str:
    """One line of what the mission achieved (report.json has the rest)."""
    missing = report.get("health", {}).get("missing") or []
    strict = report.get("rocks_found_strict")
    return (
        f"mission {report.get('method')} seed {report.get('seed')}: "
        f"{report.get('rocks_found')}/{report.get('rocks_total')} rocks found"
        + (f" ({strict} strictly)" if strict is not None else "")
        + ", "
        f"{report.get('path_length_m', 0.0):.0f} m driven, {report.get('images')} images, "
        f"{report.get('false_detections')} false detections"
        + (f"; missing: {', '.join(missing)}" if missing else "")
        + (f"; {report['outcome']}" if str(report.get("outcome", "")).startswith(("ab", "not"))
           else "")
    )


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    console = None if args.quiet else terminal()  # the live view needs a terminal
    # on a terminal the launcher's own lines print above the live view
    where = {"handlers": [RichHandler(console=console, show_path=False)]} if console else {
        "stream": sys.stderr
    }
    logging.basicConfig(
        level=logging.INFO,
        format="%(name)s: %(message)s" if console else
        "%(asctime)s %(levelname)-7s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
        **where,
    )
    with contextlib.suppress(KeyboardInterrupt):
        return asyncio.run(run(args, console))
    return 130


if __name__ == "__main__":
    sys.exit(main())
