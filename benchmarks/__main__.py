"""``python -m benchmarks perf`` (and the other benchmark commands)."""

import sys

from benchmarks.cli import main

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
