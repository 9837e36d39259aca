"""The store, shared by the offline side and the server: content-addressed blobs, scene
catalogs and their schema, the knobs, and the smoothness LUT (docs/formats.md)."""
