#!/usr/bin/env python3
"""The benchmark of the batched kernels; see spatialgen/bench.py (`spatialgen bench`)."""

import sys

from spatialgen.bench import main

if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
