"""The offline pipeline, one sub-package per stage (docs/architecture.md):

``data`` → ``train`` (→ the ``scene`` it bakes) → ``render`` → ``encode`` → ``profile`` →
``publish`` → ``evaluate``; ``runtime`` is where the work runs (Dask, JAX's cache, progress).

Nothing here is imported by the server. Modules that need JAX import it themselves, so
``nerfhub.offline`` as a package stays importable without it.
"""
