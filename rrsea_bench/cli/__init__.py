"""The `rrsea-bench` command line, one module per command group, with its output and exit codes."""
