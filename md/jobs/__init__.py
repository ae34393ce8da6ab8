"""Jobs that combine the packages: the main report, Table I patterns, sweeps, phase diagrams, benchmarks."""
