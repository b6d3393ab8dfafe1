"""``python -m services.perception`` runs the service.

Training and evaluation are ``python -m services.perception.training {train,evaluate}``.
"""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] in ("train", "evaluate"):
        print(
            f"perception: {argv[0]} moved to python -m services.perception.training {argv[0]}",
            file=sys.stderr,
        )
        return 2
    from common.service import run_service
    from services.perception.service import PerceptionService

    return run_service(PerceptionService, argv)


if __name__ == "__main__":
    sys.exit(main())
