"""`python -m rrsea_bench`: the same command line as `rrsea-bench`."""

from rrsea_bench.cli.entry import main

main()
