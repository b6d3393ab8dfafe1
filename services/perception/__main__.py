"""``python -m services.perception`` runs the service; ``... train`` / ``... evaluate`` the CLIs."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "train":
        from services.perception.train import main as train_main

        return train_main(argv[1:])
    if argv and argv[0] == "evaluate":
        from services.perception.evaluate import main as evaluate_main

        return evaluate_main(argv[1:])
    from common.service import run_service
    from services.perception.service import PerceptionService

    return run_service(PerceptionService, argv)


if __name__ == "__main__":
    sys.exit(main())
