"""``make demo``: load every shipped model and print its problem."""

from pathlib import Path

import symilc


def main() -> None:
    for path in sorted(Path("models").glob("*.py")):
        print(symilc.load_problem(path))


if __name__ == "__main__":
    main()
