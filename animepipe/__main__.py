import sys

from .cli import main

# Guarded: multiprocessing workers re-import the main module.
if __name__ == "__main__":
    sys.exit(main())
