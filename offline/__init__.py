"""Offline pipeline: datasets, the scene representation, the reference renderer, metrics,
training, baking, encoders and profiling.

Nothing here is imported by the server. Modules that need JAX import it themselves, so
``nerfhub.offline`` as a package stays importable without it.
"""
