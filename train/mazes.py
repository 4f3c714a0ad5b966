"""``python -m train.mazes``: the dataset job under its earlier name (``train.datasets``), kept
for the commands in the docs and earlier notes."""
import sys

from train.datasets import main

if __name__ == "__main__":
    sys.exit(main())
