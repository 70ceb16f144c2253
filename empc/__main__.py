import sys

from empc.cli.main import main

if __name__ == "__main__":      # not in the tree's worker processes, which import this module as well
    sys.exit(main())
