"""Bundled scenario files (``barlift run paper`` finds ``paper.toml`` here)."""
