import sys

from .cli import main

# guarded: Dask worker processes started by `warp-clumps batch` import this module again
if __name__ == "__main__":
    sys.exit(main())
