"""The representation every stage passes: mesh, feature atlas, slimmable MLP, folder format."""
