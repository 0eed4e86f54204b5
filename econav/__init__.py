"""econav: energy-aware navigation for a Pioneer 3-AT class rover. The package holds the CLI."""

__version__ = "0.1.0"
