"""Proactive training (paper §3.1): grid field, surface, texels, slimmable MLP, SMF."""
