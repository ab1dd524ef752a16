"""Reproduce the paper's Table IX on a synthetic twin, with wirenet's own detector beside it.

    python examples/reproduce_table_ix.py --per-cell 5 --seed 7 --dir twin-eval

Builds a full-resolution twin (``--per-cell`` images per session and view), runs the paper's four
methods on the OpenCV engine and the default ``wirenet`` preset on torch, and prints detection
rates per view x session beside the paper's numbers. It is ``wirenet demo`` with a larger default.
"""

import argparse
import sys

from wirenet.cli import main

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--per-cell", default="5")
    parser.add_argument("--seed", default="7")
    parser.add_argument("--scale", default="1")
    parser.add_argument("--dir", default=None)
    args = parser.parse_args()
    argv = ["demo", "--per-cell", args.per_cell, "--seed", args.seed, "--scale", args.scale]
    sys.exit(main(argv + (["--dir", args.dir] if args.dir else [])))
