"""Variant encoders (paper §3.2.2, Table 1): PNG feature images, Draco geometry, MLP blobs."""
