"""The infrastructure every room uses: atomic files, the console, devices, the cache, provenance."""
