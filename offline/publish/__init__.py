"""Publishing (paper §3.2): Pareto variants into the blob store, the catalog, the build chain."""
