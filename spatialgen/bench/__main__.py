"""``python -m spatialgen.bench``: the benchmark command."""

from spatialgen.bench.command import main

raise SystemExit(main())
