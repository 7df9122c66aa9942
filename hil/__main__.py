import sys

from hil.cli import main

if __name__ == "__main__":  # not on a re-import as __mp_main__ (a spawned worker of `hil campaign`)
    sys.exit(main())
