import sys

from wirenet.cli import main

if __name__ == "__main__":  # rendering workers are spawned: they must not rerun the CLI
    sys.exit(main())
