"""Report pages: one self-contained HTML file a run (and a suite, a grid, a plan, the catalogue)
that opens from a shared drive or a mail attachment with no network, and prints to A4."""

# How the tests, benchmarks/report_page.py and docs/figures.py start headless Chromium here: with
# no calls out at start (this machine's network is closed; each refused call costs the start).
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")
