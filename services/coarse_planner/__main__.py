"""``python -m services.coarse_planner`` runs the service; ``... plan --help``: plan in a shell."""

import sys

if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "plan":
        from services.coarse_planner import cli

        sys.exit(cli.main(sys.argv[1:]))
    from common.service import run_service
    from services.coarse_planner.service import CoarsePlannerService

    sys.exit(run_service(CoarsePlannerService))
