"""Command-line interface (``warpgs`` console script)."""
