"""``python -m services.perception.training {train,evaluate} ...``: the two CLIs by name."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "train":
        from services.perception.training.train import main as train_main

        return train_main(argv[1:])
    if argv and argv[0] == "evaluate":
        from services.perception.training.evaluate import main as evaluate_main

        return evaluate_main(argv[1:])
    print("usage: python -m services.perception.training {train,evaluate} ...", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
