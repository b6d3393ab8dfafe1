"""A minimal service for foundation tests: echoes drive requests, counts ticks it hears."""

from __future__ import annotations

import sys
from typing import ClassVar

from common.messages import Ack, ClockTick, DriveRequest
from common.service import Port, Service, ServiceConfig, run_service


class EchoConfig(ServiceConfig):
    greeting: str = "hello"


class EchoService(Service):
    name = "echo"
    config_type = EchoConfig
    ports: ClassVar = (Port("serve", "drive", DriveRequest, Ack), Port("sub", "clock", ClockTick))

    async def start(self) -> None:
        async def drive(req: DriveRequest) -> Ack:
            if req.x < 0:
                raise ValueError(f"x={req.x} m is outside the workspace")
            return Ack(detail=f"{self.config.greeting} {req.x:g} {req.y:g} t={self.clock.now:g}")

        self.serve("drive", drive)


if __name__ == "__main__":
    sys.exit(run_service(EchoService))
