"""Start the retask operator console (same as ``retask console``). See ``--help`` and docs/api.md."""

import sys

from console.startup import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
