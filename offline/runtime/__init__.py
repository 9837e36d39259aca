"""Where offline work runs: Dask or local processes, JAX's compilation cache, progress bars."""
