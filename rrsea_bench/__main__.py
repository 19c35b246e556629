"""`python -m rrsea_bench`: the same command line as `rrsea-bench`."""

from rrsea_bench.cli_entry import main

main()
