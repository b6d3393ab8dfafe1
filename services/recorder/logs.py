"""The services' log files (``<out>/logs/<service>.log``, kept by the launcher) as log records.

A service's line reads ``HH:MM:SS.mmm LEVEL   logger: message`` (`common.service`); other
lines (a traceback, the simulator's C-level noise, the router's) keep the service's name and
level INFO, so nothing is lost. `LogTail` reads what was appended since the last call, whole
lines only.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

LINE = re.compile(r"^\d\d:\d\d:\d\d\.\d{3} (DEBUG|INFO|WARNING|ERROR|CRITICAL)\s+([^:\s]+): (.*)$")


@dataclass(frozen=True)
class LogLine:
    level: str
    name: str
    message: str


def parse_line(service: str, line: str) -> LogLine:
    """One line of ``service``'s log (see the module docstring)."""
    match = LINE.match(line)
    if match is None:
        return LogLine("INFO", service, line)
    level, name, message = match.groups()
    return LogLine(level, name, message)


@dataclass
class LogTail:
    """Follows every ``*.log`` of ``directory`` (files may appear later); ``skip`` names
    services not to read (the recorder's own log would echo itself)."""

    directory: Path
    skip: frozenset[str] = frozenset()
    _offsets: dict[Path, int] = field(default_factory=dict)
    _partial: dict[Path, str] = field(default_factory=dict)

    def read(self) -> list[LogLine]:
        """Lines appended since the last call, file by file."""
        out: list[LogLine] = []
        if not self.directory.is_dir():
            return out
        for path in sorted(self.directory.glob("*.log")):
            if path.stem in self.skip:
                continue
            offset = self._offsets.get(path, 0)
            try:
                with open(path, "rb") as fh:
                    fh.seek(offset)
                    chunk = fh.read()
            except OSError:
                continue
            if not chunk:
                continue
            self._offsets[path] = offset + len(chunk)
            text = self._partial.pop(path, "") + chunk.decode(errors="replace")
            *lines, rest = text.split("\n")
            if rest:
                self._partial[path] = rest
            out += [parse_line(path.stem, line) for line in lines if line.strip()]
        return out
