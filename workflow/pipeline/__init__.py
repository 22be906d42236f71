"""Project runs: config loading (config.py), the stage runner (runner.py), the cache (cache.py)."""
