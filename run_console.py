"""Start the retask operator console (same as ``retask console``). See ``--help`` and docs/api.md."""

import sys

from console.cli import main

if __name__ == "__main__":
    sys.exit(main(["console", *sys.argv[1:]]))
