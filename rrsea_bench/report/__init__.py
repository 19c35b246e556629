"""Report pages: one self-contained HTML file a run (and a suite, a grid, a plan, the catalogue)
that opens from a shared drive or a mail attachment with no network, and prints to A4."""

# How the tests, benchmarks/report_page.py and docs/figures.py start headless Chromium here: with
# no calls out at start (this machine's network is closed; each refused call costs the start).
CHROMIUM_ARGS = ("--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                 "--disable-background-networking", "--disable-component-update", "--disable-sync")
# True in a page once every chart on it is drawn (charts.js marks each figure data-rendered).
CHARTS_DRAWN_JS = "document.querySelectorAll('figure.chart:not([data-rendered])').length === 0"


def chromium_path() -> str | None:
    """Debian's Chromium (`apt-get install chromium`), where this machine has it."""
    import shutil

    return shutil.which("chromium") or shutil.which("chromium-browser")
