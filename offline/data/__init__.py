"""Datasets (stage 0): cameras, the Blender and LLFF layouts, the built-in scene, images."""
