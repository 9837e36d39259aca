"""Content-addressed blob store, scene catalog and the diskcache edge cache (issue 4/5)."""
