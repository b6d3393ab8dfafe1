"""python -m services.map_server — run the map server."""

import sys

from common.service import run_service
from services.map_server.service import MapServer

if __name__ == "__main__":
    sys.exit(run_service(MapServer))
