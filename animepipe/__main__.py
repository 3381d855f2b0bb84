import sys

from animepipe.cli import main

# Guarded: multiprocessing workers re-import the main module.
if __name__ == "__main__":
    sys.exit(main())
