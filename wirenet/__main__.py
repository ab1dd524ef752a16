import sys

from wirenet.cli import main

sys.exit(main())
