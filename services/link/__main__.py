"""``python -m services.link``: the Earth-Mars link (`service.LinkService`)."""

import sys

from common.service import run_service
from services.link.service import LinkService

if __name__ == "__main__":
    sys.exit(run_service(LinkService))
